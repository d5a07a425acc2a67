//! Network and normalisation settings, stored in every model package.

use serde::{Deserialize, Serialize};

use crate::error::{PredictorError, Result};

/// Widths of each CMLP's 1×1-convolution layers (§IV-B).
pub const CMLP_WIDTHS: [i64; 5] = [64, 128, 256, 512, 1024];
/// Length of a CMLP's combined feature vector: the max-pooled outputs of its
/// last four layers, 128 + 256 + 512 + 1024 (§IV-B).
pub const CMLP_FEATURE_DIM: i64 = 1920;
/// Widths of the discriminator's serial MLP (§IV-C).
pub const DISCRIMINATOR_WIDTHS: [i64; 4] = [128, 256, 512, 1024];
/// Length of the discriminator's latent vector m: 256 + 512 + 1024 (§IV-C).
pub const DISCRIMINATOR_LATENT_DIM: i64 = 1792;
/// Widths of the discriminator's fully connected head (§IV-C).
pub const DISCRIMINATOR_FC_WIDTHS: [i64; 4] = [512, 256, 64, 1];
/// Channels of each resolution's input: T (3), Λ (3), Σ (3) (§IV-A).
pub const INPUT_CHANNELS: i64 = 9;

/// Shape of the SPN and how its inputs and outputs are scaled.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SpnConfig {
    /// The object kind the model was trained for ("cable", "loop", "sheet", ...).
    pub object_kind: String,
    /// N: points per shape.
    pub n_points: usize,
    /// δ: the resolution scale between high, mid and low (2 in §VII-E).
    pub delta: usize,
    /// Predict ĉ_{k+1} − c̄_k instead of ĉ_{k+1} itself.
    pub residual: bool,
    /// Standardise c, r and u (and the target) with training-set statistics.
    pub normalise: bool,
    /// What a residual prediction is added to. Left out of the file at its default,
    /// so that packages written before it keep their bytes and id.
    #[serde(default, skip_serializing_if = "is_default")]
    pub base: ResidualBase,
    /// How V becomes M (left out of the file at its default, as `base`).
    #[serde(default, skip_serializing_if = "is_default")]
    pub head: Head,
}

fn is_default<T: Default + PartialEq>(value: &T) -> bool {
    *value == T::default()
}

/// What the network's residual output is added to.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ResidualBase {
    /// ĉ_{k+1} = c̄_k + σ_Δ·M: the network learns the whole step.
    #[default]
    Shape,
    /// ĉ_{k+1} = c̄_k + J_c·u_k + σ_Δ·M, J_c the least-squares point Jacobian of the
    /// training split (stored in the package): the network learns only what the
    /// linear model misses, and starts out as that model.
    Linear,
    /// ĉ_{k+1} = c̄_k + J_c·u_k + A·(z_k − z̄) + b + σ_Δ·M, with z_k = (c̄_k, r_k): the
    /// affine least-squares model of the training split in the shape and the gripper
    /// position as well as the command (ridge-regularised, stored in the package). A
    /// quasi-static object's shapes lie near a low-dimensional set, and the state term
    /// pulls a noisy c̄_k onto it: through the camera edge it is what brings the rollout
    /// error under the linear J_c's. Fed its own predictions under an occluder, the pull is
    /// a bias that adds up where the run leaves the shapes it was trained on: trained on
    /// babbling around the start it filled the cable worse than `linear`, and on babbling
    /// over the task box every object better (experiments/README.md, "Fill").
    Affine,
}

/// The layer from V (1920×3) to M (N×3).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Head {
    /// Fig. 49 as drawn: a 1-D convolution of kernel 1, so column j of M (coordinate j
    /// of every point) is read from column j of V (resolution j) alone.
    #[default]
    PerColumn,
    /// One fully connected layer from all of V (5760) to all of M (3N): every
    /// coordinate sees all three resolutions.
    Mixed,
}

/// The architecture `shapeservo train` and the experiments train by default: the one the
/// README's ablation table measured best.
pub const DEFAULT_ARCH: Arch = Arch::Linear;

/// The named architectures of `shapeservo train --arch`, measured against each other
/// in the README's ablation table.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Arch {
    /// The network of Fig. 49, residual on c̄_k (what every package before `--arch` holds).
    Paper,
    /// The paper's network as a correction of the linear J_c model.
    Linear,
    /// The paper's encoder with the mixing head, residual on c̄_k.
    Mixed,
    /// The mixing head, as a correction of the linear J_c model.
    LinearMixed,
    /// The paper's network as a correction of the affine model in c̄_k, r_k and u_k.
    Affine,
}

impl Arch {
    /// Every named architecture, in the ablation table's order.
    pub const ALL: [Arch; 5] = [Arch::Paper, Arch::Linear, Arch::Mixed, Arch::LinearMixed, Arch::Affine];

    pub fn name(self) -> &'static str {
        match self {
            Arch::Paper => "paper",
            Arch::Linear => "linear",
            Arch::Mixed => "mixed",
            Arch::LinearMixed => "linear-mixed",
            Arch::Affine => "affine",
        }
    }

    fn parts(self) -> (ResidualBase, Head) {
        match self {
            Arch::Paper => (ResidualBase::Shape, Head::PerColumn),
            Arch::Linear => (ResidualBase::Linear, Head::PerColumn),
            Arch::Mixed => (ResidualBase::Shape, Head::Mixed),
            Arch::LinearMixed => (ResidualBase::Linear, Head::Mixed),
            Arch::Affine => (ResidualBase::Affine, Head::PerColumn),
        }
    }
}

impl std::fmt::Display for Arch {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl std::str::FromStr for Arch {
    type Err = PredictorError;

    fn from_str(s: &str) -> Result<Self> {
        Arch::ALL.into_iter().find(|a| a.name() == s).ok_or_else(|| {
            let names: Vec<&str> = Arch::ALL.iter().map(|a| a.name()).collect();
            PredictorError::InvalidConfig(format!("unknown architecture {s:?}: one of {}", names.join(", ")))
        })
    }
}

impl SpnConfig {
    /// The paper's setting (δ = 2) with residual prediction and normalisation on,
    /// which measured best here (see README).
    pub fn new(object_kind: impl Into<String>, n_points: usize) -> Self {
        Self::with_arch(object_kind, n_points, Arch::Paper)
    }

    /// Residual and normalised, with the base and head of `arch`.
    pub fn with_arch(object_kind: impl Into<String>, n_points: usize, arch: Arch) -> Self {
        let (base, head) = arch.parts();
        Self { object_kind: object_kind.into(), n_points, delta: 2, residual: true, normalise: true, base, head }
    }

    /// The named architecture this config is, if it is one (residual and normalised).
    pub fn arch(&self) -> Option<Arch> {
        if !(self.residual && self.normalise) {
            return None;
        }
        Arch::ALL.into_iter().find(|a| a.parts() == (self.base, self.head))
    }

    /// Checks that the three resolutions N, N/δ, N/δ² are whole and non-empty.
    pub fn validate(&self) -> Result<()> {
        if self.object_kind.is_empty() {
            return Err(PredictorError::InvalidConfig("object_kind is empty".into()));
        }
        if self.delta < 2 {
            return Err(PredictorError::InvalidConfig(format!("delta must be at least 2, got {}", self.delta)));
        }
        let d2 = self.delta * self.delta;
        if self.n_points < d2 || !self.n_points.is_multiple_of(d2) {
            return Err(PredictorError::InvalidConfig(format!(
                "n_points {} must be a positive multiple of delta² = {d2}",
                self.n_points
            )));
        }
        if self.base != ResidualBase::Shape && !self.residual {
            return Err(PredictorError::InvalidConfig("a linear or affine base needs residual prediction".into()));
        }
        if self.n_points > 4096 {
            return Err(PredictorError::InvalidConfig(format!("n_points {} is above 4096", self.n_points)));
        }
        Ok(())
    }

    /// N/δ.
    pub fn n_mid(&self) -> usize {
        self.n_points / self.delta
    }

    /// N/δ².
    pub fn n_low(&self) -> usize {
        self.n_points / (self.delta * self.delta)
    }
}

/// Affine scaling of the network's inputs and outputs, fitted on the training split.
///
/// Inputs: T = (c − c_mean)/c_scale, Λ = (r − r_mean)/r_scale, Σ = u/u_scale.
/// Output M: ĉ = c̄_k + delta_scale·M when residual, else ĉ = c_mean + c_scale·M.
/// c uses one isotropic scale so the network sees undistorted shapes.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Normalisation {
    pub c_mean: [f64; 3],
    pub c_scale: f64,
    pub r_mean: [f64; 3],
    pub r_scale: [f64; 3],
    pub u_scale: [f64; 3],
    pub delta_scale: f64,
}

impl Normalisation {
    /// No scaling at all.
    pub fn identity() -> Self {
        Self { c_mean: [0.0; 3], c_scale: 1.0, r_mean: [0.0; 3], r_scale: [1.0; 3], u_scale: [1.0; 3], delta_scale: 1.0 }
    }

    /// Rejects zero, negative or non-finite scales, which would make NaN.
    pub fn validate(&self) -> Result<()> {
        let scales = [self.c_scale, self.delta_scale]
            .into_iter()
            .chain(self.r_scale)
            .chain(self.u_scale);
        for s in scales {
            if !(s.is_finite() && s > 0.0) {
                return Err(PredictorError::InvalidConfig(format!("normalisation scale {s} is not positive and finite")));
            }
        }
        let means = self.c_mean.into_iter().chain(self.r_mean);
        for m in means {
            if !m.is_finite() {
                return Err(PredictorError::InvalidConfig(format!("normalisation mean {m} is not finite")));
            }
        }
        Ok(())
    }
}
