//! Camera edge node core: RGB-D frame sources, extraction of ordered shapes from
//! images (§VII-A, Fig. 17), and occlusion-aware fusion with predictions.
//!
//! The pipeline for one frame is `FrameSource::next_frame` → `Extractor::extract`
//! → `Fusion::fuse`, then the feature fit: [`pipeline::CameraPipeline`]. Only [`node`]
//! touches the network: it runs that pipeline and publishes observations over Zenoh.

pub mod calibration;
mod config;
mod contour;
mod error;
mod extract;
mod frame;
mod fusion;
mod geometry;
pub mod mask;
pub mod node;
pub mod pipeline;
#[cfg(feature = "realsense")]
pub mod realsense;
mod realsense_config;
mod replay;
mod sim_source;
mod skeleton;
pub mod tune;

pub use config::{ExtractionConfig, OccluderConfig, ShapeSpec};
pub use error::CameraError;
pub use extract::{
    EXTRACTION_REVISION,
    ExtractedShape, Extraction, Extractor, ObservedRun, OcclusionReport, RegistrationInput, ShapeKind, StartAnchor, Unusable,
};
pub use frame::{Distortion, FrameMeta, FrameSource, Intrinsics, RgbdFrame, ThreadedSource};
pub use fusion::{
    FilledFrom, FusedShape, Fusion, FusionConfig, FusionOutcome, FusionUnusable, NearestPointRegistrar, Prediction, PredictionShift,
    Registered, Registrar, ShapeRegistrar, anchor_ends, keep_closed_order, resample_by_length, resample_to_length,
};
pub use mask::HsvRange;
pub use realsense_config::{DepthFilters, DepthPreset, RealSenseConfig};
pub use replay::{RecordingSource, RecordingWriter, ReplaySource};
pub use sim_source::{GroundTruth, SimSource, rendered_to_frame};
