//! Shape prediction network (SPN, §IV of the paper): predicts the next shape
//! ĉ_{k+1} from (c̄_k, r_k, u_k) so shape servoing goes on while the camera is
//! covered. Training, model packages, a threaded inference engine with hot swap,
//! and an honest evaluation against trivial baselines. See README.md.

#[cfg(feature = "sim")]
pub mod babbling;
pub mod config;
pub mod dataset;
pub mod error;
pub mod eval;
pub mod load;
pub mod model;
pub mod node;
pub mod package;
pub mod predictor;
pub mod service;
pub mod train;

pub use config::{Arch, Head, Normalisation, ResidualBase, SpnConfig, DEFAULT_ARCH};
pub use dataset::{PredictInput, Sample, StoredBase};
pub use error::{PredictorError, Result};
pub use eval::{evaluate, AffineModel, AffineParts, ErrorRow, EvalReport, LinearJacobian};
pub use package::{ModelId, ModelPackage, PackageMetadata};
pub use predictor::Predictor;
pub use service::{
    CanaryLimit, Compatibility, ModelRegistry, Prediction, PredictorHandle, Ticket, WorkerOptions, CANARY_ERROR_FACTOR, LIVE_CANARY_SAMPLES,
    LIVE_CANARY_STRIDE,
};
pub use train::{train, TrainOptions};

/// The compute device the predictor runs on: CUDA where libtorch sees one, else CPU.
pub fn default_device() -> tch::Device {
    tch::Device::cuda_if_available()
}

#[cfg(test)]
mod tests {
    #[test]
    fn libtorch_runs_a_tensor_op() {
        let a = tch::Tensor::from_slice(&[1.0f32, 2.0, 3.0]);
        let b = (&a * 2.0).sum(tch::Kind::Float);
        assert_eq!(b.double_value(&[]), 12.0);
    }
}
