//! The crate's one error type.

/// Everything that can go wrong in training, packaging, inference and hot swap.
#[derive(Debug, thiserror::Error)]
pub enum PredictorError {
    /// A configuration value is out of range (N, δ, batch size, ζ weights, ...).
    #[error("invalid config: {0}")]
    InvalidConfig(String),
    /// An input to training or inference has the wrong size or is not finite.
    #[error("invalid input: {0}")]
    InvalidInput(String),
    /// The dataset is too small or inconsistent.
    #[error("invalid dataset: {0}")]
    InvalidDataset(String),
    /// libtorch reported an error.
    #[error("libtorch: {0}")]
    Torch(#[from] tch::TchError),
    /// Reading or writing a file failed.
    #[error("i/o: {0}")]
    Io(#[from] std::io::Error),
    /// Metadata JSON could not be encoded or decoded.
    #[error("metadata json: {0}")]
    Json(#[from] serde_json::Error),
    /// Farthest point sampling rejected the shape.
    #[error("farthest point sampling: {0}")]
    Sampling(String),
    /// The package bytes are not a well-formed model package.
    #[error("malformed package: {0}")]
    MalformedPackage(String),
    /// The package's SHA-256 does not match its content.
    #[error("package checksum mismatch: recorded {recorded}, computed {computed}")]
    ChecksumMismatch { recorded: String, computed: String },
    /// The package was trained for another object kind or point count.
    #[error("package incompatible with the running config: {0}")]
    Incompatible(String),
    /// The canary inference on the bundled sample failed its check.
    #[error("canary rejected the package: {0}")]
    CanaryFailed(String),
    /// The network produced NaN or infinite values.
    #[error("non-finite prediction: {0}")]
    NonFinite(String),
    /// Training diverged (non-finite loss).
    #[error("training diverged at epoch {epoch}: {what}")]
    Diverged { epoch: usize, what: String },
    /// There is no previous model to roll back to.
    #[error("no previous model to roll back to")]
    NoPreviousModel,
    /// A newer request for the same cell replaced this one before it ran.
    #[error("superseded by a newer request for cell {0}")]
    Superseded(String),
    /// The worker thread is gone (stopped or panicked).
    #[error("predictor worker stopped")]
    WorkerStopped,
    /// Zenoh refused an operation (open, declare, put, reply).
    #[error("zenoh: {0}")]
    Transport(String),
    /// A wire message could not be built or encoded.
    #[error("protocol: {0}")]
    Protocol(String),
    /// The Python interop script failed.
    #[error("python: {0}")]
    Python(String),
}

/// Result alias of this crate.
pub type Result<T> = std::result::Result<T, PredictorError>;
