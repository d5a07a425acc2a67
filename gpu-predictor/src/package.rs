//! The model package: one file holding JSON metadata, the encoder weights
//! (safetensors layout, readable from Python with numpy alone) and a SHA-256.
//!
//! Layout, all integers little-endian:
//! `MAGIC (8) | meta_len u64 | meta JSON | weights_len u64 | weights | sha256 (32)`,
//! the checksum covering every byte before it.

use std::collections::BTreeMap;
use std::path::Path;

use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};
use tch::{nn, Kind, Tensor};

use crate::config::{Normalisation, SpnConfig};
use crate::dataset::Sample;
use crate::error::{PredictorError, Result};

/// First bytes of every package file.
pub const MAGIC: &[u8; 8] = b"SSSPN\0\0\x01";
/// Version of the metadata layout.
pub const FORMAT_VERSION: u32 = 1;

/// What training measured, stored with the weights.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrainingSummary {
    pub train_samples: usize,
    pub validation_samples: usize,
    pub epochs_run: usize,
    pub best_epoch: usize,
    /// Per-epoch mean training loss L (eq. (59)).
    pub train_loss: Vec<f64>,
    /// Per-epoch validation L_mre (eq. (57)) in the output space.
    pub validation_loss: Vec<f64>,
    /// Mean per-point error of the best model on the validation split, m.
    pub validation_mean_point_error_m: f64,
    /// The same for the "no change" predictor, for comparison, m.
    pub validation_no_change_error_m: f64,
    /// The same for the linear model c̄_k + J_c·u_k, J_c fitted on the training split, m
    /// (absent in packages written before it was measured, and where Σ u uᵀ is singular).
    /// Left out of the file when absent, so that an older package reads back to the same
    /// bytes, and keeps its id.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub validation_linear_error_m: Option<f64>,
    pub seconds: f64,
    /// Wall time of each epoch's training steps (validation not included), s. Left out of
    /// the file when empty (packages written before it was measured).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub epoch_seconds: Vec<f64>,
    pub seed: u64,
    pub learning_rate: f64,
    pub batch_size: usize,
    pub zeta_mre: f64,
    /// Steps of the training loss ([`crate::TrainOptions::rollout_steps`]). Left out of
    /// the file at 1, what every package before it was trained with, so that those keep
    /// their bytes and id.
    #[serde(default = "one_step", skip_serializing_if = "is_one_step")]
    pub rollout_steps: usize,
}

fn one_step() -> usize {
    1
}

fn is_one_step(steps: &usize) -> bool {
    *steps == 1
}

/// A validation sample bundled for the canary check at install time, with what
/// the model predicted for it when it was packaged.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Canary {
    pub sample: Sample,
    pub expected_prediction: Vec<[f64; 3]>,
    pub expected_error_m: f64,
}

/// Everything about a model except its weights.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PackageMetadata {
    pub format_version: u32,
    pub config: SpnConfig,
    pub normalisation: Normalisation,
    pub training: TrainingSummary,
    pub canary: Canary,
    /// Version of this crate that wrote the package.
    pub producer: String,
    /// J_c (3N rows of 3: point j's x, y, z rows are 3j, 3j + 1, 3j + 2), fitted on the
    /// training split, for a model on the linear base (`config.base`). Left out of the
    /// file when absent.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub linear_jacobian: Option<Vec<[f64; 3]>>,
    /// The affine model fitted on the training split, for a model on the affine base.
    /// Left out of the file when absent.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub affine_base: Option<crate::eval::AffineParts>,
}

impl PackageMetadata {
    /// Checks the config, the normalisation, and that a model on the linear (affine) base
    /// holds a J_c (an affine model) that fits its N and the x, y, z layout of the
    /// features; returns that model.
    pub fn validate(&self) -> Result<crate::dataset::StoredBase> {
        self.config.validate()?;
        self.normalisation.validate()?;
        self.stored_base()
    }

    /// The stored base model, checked against the config: present for its base, and
    /// finite and of N's sizes wherever present.
    fn stored_base(&self) -> Result<crate::dataset::StoredBase> {
        use crate::config::ResidualBase;
        use crate::dataset::StoredBase;
        let malformed =
            |what: &str, e: PredictorError| PredictorError::MalformedPackage(format!("the package's {what} does not fit its model: {e}"));
        let n = self.config.n_points;
        let jc = match &self.linear_jacobian {
            Some(rows) => Some(crate::eval::LinearJacobian::from_rows(rows, n).map_err(|e| malformed("J_c", e))?),
            None => None,
        };
        let affine = match &self.affine_base {
            Some(parts) => Some(crate::eval::AffineModel::from_parts(parts, n).map_err(|e| malformed("affine model", e))?),
            None => None,
        };
        match (self.config.base, jc, affine) {
            (ResidualBase::Shape, _, _) => Ok(StoredBase::None),
            (ResidualBase::Linear, Some(jc), _) => Ok(StoredBase::Linear(jc)),
            (ResidualBase::Affine, _, Some(a)) => Ok(StoredBase::Affine(a)),
            (ResidualBase::Linear, None, _) => Err(PredictorError::MalformedPackage(
                "the model corrects the linear J_c model, but the package holds no J_c".into(),
            )),
            (ResidualBase::Affine, _, None) => {
                Err(PredictorError::MalformedPackage("the model corrects the affine model, but the package holds none".into()))
            }
        }
    }
}

/// A model package in memory.
#[derive(Clone, Debug, PartialEq)]
pub struct ModelPackage {
    pub metadata: PackageMetadata,
    /// Encoder weights in safetensors layout.
    pub weights: Vec<u8>,
}

/// Short model identifier: the first 16 hex digits of the package's SHA-256.
pub type ModelId = String;

impl ModelPackage {
    /// Serialises to the file layout, checksum included.
    pub fn to_bytes(&self) -> Result<Vec<u8>> {
        let meta = serde_json::to_vec(&self.metadata)?;
        let mut out = Vec::with_capacity(8 + 16 + meta.len() + self.weights.len() + 32);
        out.extend_from_slice(MAGIC);
        out.extend_from_slice(&(meta.len() as u64).to_le_bytes());
        out.extend_from_slice(&meta);
        out.extend_from_slice(&(self.weights.len() as u64).to_le_bytes());
        out.extend_from_slice(&self.weights);
        let digest = Sha256::digest(&out);
        out.extend_from_slice(&digest);
        Ok(out)
    }

    /// Parses and checks the checksum; any truncation or flipped byte is an error.
    pub fn from_bytes(bytes: &[u8]) -> Result<Self> {
        let body_len = bytes
            .len()
            .checked_sub(32)
            .ok_or_else(|| PredictorError::MalformedPackage(format!("only {} bytes", bytes.len())))?;
        let (body, recorded) = bytes.split_at(body_len);
        let computed = Sha256::digest(body);
        if computed.as_slice() != recorded {
            return Err(PredictorError::ChecksumMismatch { recorded: hex::encode(recorded), computed: hex::encode(computed) });
        }
        if body.len() < 8 || &body[..8] != MAGIC {
            return Err(PredictorError::MalformedPackage("bad magic".into()));
        }
        let mut cursor = 8;
        let meta = take_block(body, &mut cursor)?;
        let weights = take_block(body, &mut cursor)?;
        if cursor != body.len() {
            return Err(PredictorError::MalformedPackage(format!("{} trailing bytes", body.len() - cursor)));
        }
        let metadata: PackageMetadata = serde_json::from_slice(meta)?;
        if metadata.format_version != FORMAT_VERSION {
            return Err(PredictorError::MalformedPackage(format!(
                "format version {} (this build reads {FORMAT_VERSION})",
                metadata.format_version
            )));
        }
        metadata.validate()?;
        Ok(Self { metadata, weights: weights.to_vec() })
    }

    /// The model id of these exact bytes.
    pub fn id(&self) -> Result<ModelId> {
        Ok(id_of(&self.to_bytes()?))
    }

    /// Writes the package file.
    pub fn save(&self, path: impl AsRef<Path>) -> Result<()> {
        std::fs::write(path, self.to_bytes()?)?;
        Ok(())
    }

    /// Reads and verifies a package file.
    pub fn load(path: impl AsRef<Path>) -> Result<Self> {
        Self::from_bytes(&std::fs::read(path)?)
    }
}

/// Model id of package bytes (their checksum trailer, as hex, shortened).
pub fn id_of(bytes: &[u8]) -> ModelId {
    let tail = &bytes[bytes.len().saturating_sub(32)..];
    let mut id = hex::encode(tail);
    id.truncate(16);
    id
}

fn take_block<'a>(body: &'a [u8], cursor: &mut usize) -> Result<&'a [u8]> {
    let len_end = cursor.checked_add(8).filter(|&e| e <= body.len());
    let len_end = len_end.ok_or_else(|| PredictorError::MalformedPackage("truncated length".into()))?;
    let mut len_bytes = [0u8; 8];
    len_bytes.copy_from_slice(&body[*cursor..len_end]);
    let len = usize::try_from(u64::from_le_bytes(len_bytes))
        .map_err(|_| PredictorError::MalformedPackage("block length overflows".into()))?;
    let end = len_end
        .checked_add(len)
        .filter(|&e| e <= body.len())
        .ok_or_else(|| PredictorError::MalformedPackage("truncated block".into()))?;
    *cursor = end;
    Ok(&body[len_end..end])
}

#[derive(Serialize, Deserialize)]
struct TensorEntry {
    dtype: String,
    shape: Vec<i64>,
    data_offsets: [usize; 2],
}

/// Encodes every variable of `vs` (parameters and batch-norm running statistics)
/// as float32 in the safetensors layout, names sorted.
pub fn encode_weights(vs: &nn::VarStore) -> Result<Vec<u8>> {
    let vars: BTreeMap<String, Tensor> = vs.variables().into_iter().collect();
    let mut header = BTreeMap::new();
    let mut data: Vec<u8> = Vec::new();
    for (name, t) in &vars {
        let values = Vec::<f32>::try_from(t.f_to_kind(Kind::Float)?.f_to_device(tch::Device::Cpu)?.f_contiguous()?.f_view([-1])?)?;
        let start = data.len();
        for v in &values {
            data.extend_from_slice(&v.to_le_bytes());
        }
        header.insert(name.clone(), TensorEntry { dtype: "F32".into(), shape: t.size(), data_offsets: [start, data.len()] });
    }
    let mut header_json = serde_json::to_vec(&header)?;
    // safetensors pads the header with spaces to an 8-byte boundary.
    while header_json.len() % 8 != 0 {
        header_json.push(b' ');
    }
    let mut out = Vec::with_capacity(8 + header_json.len() + data.len());
    out.extend_from_slice(&(header_json.len() as u64).to_le_bytes());
    out.extend_from_slice(&header_json);
    out.extend_from_slice(&data);
    Ok(out)
}

/// Copies weights encoded by [`encode_weights`] into `vs`; every variable of `vs`
/// must be present with the same shape.
pub fn decode_weights_into(bytes: &[u8], vs: &nn::VarStore) -> Result<()> {
    let mut cursor = 0;
    let header = take_block(bytes, &mut cursor)?;
    let header: BTreeMap<String, TensorEntry> = serde_json::from_slice(header)?;
    let data = &bytes[cursor..];
    let vars = vs.variables();
    if vars.len() != header.len() {
        return Err(PredictorError::MalformedPackage(format!(
            "package has {} tensors, the network {}",
            header.len(),
            vars.len()
        )));
    }
    for (name, mut var) in vars {
        let entry = header
            .get(&name)
            .ok_or_else(|| PredictorError::MalformedPackage(format!("missing tensor {name}")))?;
        if entry.dtype != "F32" || entry.shape != var.size() {
            return Err(PredictorError::MalformedPackage(format!(
                "tensor {name}: {} {:?}, the network wants F32 {:?}",
                entry.dtype,
                entry.shape,
                var.size()
            )));
        }
        let [a, b] = entry.data_offsets;
        if a > b || b > data.len() || (b - a) % 4 != 0 {
            return Err(PredictorError::MalformedPackage(format!("tensor {name}: bad offsets")));
        }
        let values: Vec<f32> = data[a..b]
            .chunks_exact(4)
            .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
            .collect();
        let expected: i64 = entry.shape.iter().product();
        if values.len() as i64 != expected {
            return Err(PredictorError::MalformedPackage(format!("tensor {name}: size mismatch")));
        }
        let src = Tensor::f_from_slice(&values)?.f_view(entry.shape.as_slice())?.f_to_device(var.device())?;
        tch::no_grad(|| var.f_copy_(&src))?;
    }
    Ok(())
}
