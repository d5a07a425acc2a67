//! The inference engine: an SPN loaded from a package, in eval mode, under no_grad.

use tch::{nn, Device, Tensor};

use crate::dataset::{build_inputs, decode_outputs, mean_point_error, Base, NetInputs, PredictInput, StoredBase};
use crate::error::{PredictorError, Result};
use crate::model::SpnNet;
use crate::package::{decode_weights_into, id_of, ModelId, ModelPackage, PackageMetadata};

/// A loaded model. `Send` but not `Sync` (tch tensors are not); share it through
/// [`crate::PredictorHandle`].
#[derive(Debug)]
pub struct Predictor {
    net: SpnNet,
    // Owns the variables the network's tensors point into.
    _vs: nn::VarStore,
    metadata: PackageMetadata,
    /// J_c or the affine model, for a model on the linear or the affine base.
    base: StoredBase,
    id: ModelId,
    device: Device,
}

impl Predictor {
    /// Builds the network for the package's config on `device` and loads its weights.
    pub fn from_package(package: &ModelPackage, device: Device) -> Result<Self> {
        let bytes = package.to_bytes()?;
        let config = &package.metadata.config;
        let base = package.metadata.validate()?;
        let vs = nn::VarStore::new(device);
        let net = SpnNet::for_config(&vs.root(), config);
        decode_weights_into(&package.weights, &vs)?;
        Ok(Self { net, _vs: vs, metadata: package.metadata.clone(), base, id: id_of(&bytes), device })
    }

    /// Reads, verifies and loads a package file on the default device.
    pub fn load(path: impl AsRef<std::path::Path>) -> Result<Self> {
        Self::from_package(&ModelPackage::load(path)?, crate::default_device())
    }

    pub fn id(&self) -> &str {
        &self.id
    }

    pub fn metadata(&self) -> &PackageMetadata {
        &self.metadata
    }

    pub fn device(&self) -> Device {
        self.device
    }

    /// Runs `iterations` throw-away predictions on the canary so that libtorch's
    /// allocator and kernels are ready before the first real request.
    pub fn warm_up(&self, iterations: usize) -> Result<()> {
        let input = self.metadata.canary.sample.input.clone();
        for _ in 0..iterations {
            self.predict_batch(std::slice::from_ref(&input))?;
        }
        Ok(())
    }

    /// ĉ_{k+1} for each input, in one batched forward pass.
    pub fn predict_batch(&self, inputs: &[PredictInput]) -> Result<Vec<Vec<[f64; 3]>>> {
        let refs: Vec<&PredictInput> = inputs.iter().collect();
        self.predict_refs(&refs)
    }

    /// Like [`Self::predict_batch`] on borrowed inputs.
    pub fn predict_refs(&self, inputs: &[&PredictInput]) -> Result<Vec<Vec<[f64; 3]>>> {
        let cfg = &self.metadata.config;
        let norm = &self.metadata.normalisation;
        let x = build_inputs(inputs, cfg, norm, self.device)?;
        let m = tch::no_grad(|| self.net.forward_t(&x.high, &x.mid, &x.low, false));
        decode_outputs(&m, inputs, cfg, norm, Base::of(cfg, &self.base)?)
    }

    /// ĉ_{k+1} for one input.
    pub fn predict(&self, input: &PredictInput) -> Result<Vec<[f64; 3]>> {
        self.predict_batch(std::slice::from_ref(input))?
            .pop()
            .ok_or_else(|| PredictorError::InvalidInput("empty prediction".into()))
    }

    /// The raw network output M (B×N×3) for prepared inputs, for interop checks.
    pub fn raw_forward(&self, x: &NetInputs) -> Tensor {
        tch::no_grad(|| self.net.forward_t(&x.high, &x.mid, &x.low, false))
    }

    /// Mean per-point error of the canary prediction, m; errors if it is not finite.
    pub fn canary_error(&self) -> Result<f64> {
        let canary = &self.metadata.canary;
        let prediction = self.predict(&canary.sample.input)?;
        let err = mean_point_error(&prediction, &canary.sample.c_next);
        if !err.is_finite() {
            return Err(PredictorError::NonFinite("canary error".into()));
        }
        Ok(err)
    }
}
