//! The crate's single error type.

use std::path::PathBuf;

/// Everything that can go wrong between a camera and a fused shape.
///
/// A bad frame is an error of the frame, not of the node: callers count it and
/// go on with the next frame.
#[derive(Debug, thiserror::Error)]
pub enum CameraError {
    /// Buffer sizes do not match the declared image size.
    #[error("frame size mismatch: {what} has {actual} elements, expected {expected}")]
    SizeMismatch {
        what: &'static str,
        expected: usize,
        actual: usize,
    },
    /// A frame that cannot be used for a reason other than its buffer sizes.
    #[error("invalid frame: {0}")]
    InvalidFrame(String),
    /// Intrinsics that are non-finite or non-positive.
    #[error("invalid intrinsics: {0}")]
    InvalidIntrinsics(String),
    /// A configuration value out of its range.
    #[error("invalid config `{field}`: {reason}")]
    InvalidConfig { field: &'static str, reason: String },
    /// A recorded frame lacks one of its files.
    #[error("recorded frame is missing {0}")]
    MissingFile(PathBuf),
    #[error("i/o error on {path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("image error on {path}: {source}")]
    Image {
        path: PathBuf,
        #[source]
        source: image::ImageError,
    },
    #[error("json error on {path}: {source}")]
    Json {
        path: PathBuf,
        #[source]
        source: serde_json::Error,
    },
    /// A prediction or prior whose points cannot be used.
    #[error("invalid prior: {0}")]
    InvalidPrior(String),
    /// The registrar could not register the observation to its prior.
    #[error("registration failed: {0}")]
    Registration(String),
    /// Hand-eye calibration could not be done (too few or degenerate poses, no marker).
    #[error("calibration: {0}")]
    Calibration(String),
    /// Errors from the simulator behind `SimSource`.
    #[error("simulator: {0}")]
    Sim(String),
    /// Feature fitting of a fused shape failed (the `shape` crate).
    #[error("feature fit: {0}")]
    Fit(#[from] shapeservo_shape::FitError),
    /// A wire message could not be built, encoded or decoded.
    #[error("protocol: {0}")]
    Protocol(String),
    /// Zenoh declarations or publication failed.
    #[error("transport: {0}")]
    Transport(String),
    /// Errors from the RealSense SDK.
    #[error("realsense: {0}")]
    RealSense(String),
}
