//! Camera edge → planner and predictor: the fused, fitted shape of one frame.

use serde::{Deserialize, Serialize};

use crate::codec::{Message, Validate};
use crate::error::DecodeError;
use crate::header::{Header, MessageKind};
use crate::ids::{CameraId, ModelId};
use crate::limits::{MAX_FEATURES, MAX_POINTS};

/// Which feature specification a feature vector was fitted with. Features from two
/// different specs live in different coordinates and must never be compared.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[cfg_attr(feature = "schema", derive(schemars::JsonSchema))]
pub struct FeatureSpecRef {
    /// Stable content hash of the spec (see the `shape` crate).
    pub hash: u64,
    /// Length of the feature vector, p.
    pub dim: u32,
}

/// The frame a message's points are in. The camera edge publishes in the camera frame
/// (the calibration between the two is a config value, DESIGN.md); `Base` is for points
/// already mapped into the robot base frame.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[cfg_attr(feature = "schema", derive(schemars::JsonSchema))]
pub enum Frame {
    #[default]
    Camera,
    Base,
}

impl Frame {
    /// The frame's name in viewers' transforms (`camera`, `base`).
    pub fn name(self) -> &'static str {
        match self {
            Frame::Camera => "camera",
            Frame::Base => "base",
        }
    }
}

/// Where the hidden points of an observation came from.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "schema", derive(schemars::JsonSchema))]
pub enum FilledFrom {
    /// Every point was visible.
    None,
    /// Hidden points come from the predictor's one-step-ahead prediction for this frame.
    Prediction { model: ModelId, seq: u64 },
    /// Hidden points come from the last fused shape: no fresh prediction was available.
    Hold,
}

impl FilledFrom {
    /// `none`, `prediction` or `hold`, for logs and progress lines.
    pub fn label(&self) -> &'static str {
        match self {
            FilledFrom::None => "none",
            FilledFrom::Prediction { .. } => "prediction",
            FilledFrom::Hold => "hold",
        }
    }
}

/// One camera frame turned into an ordered shape and its features (tick k).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "schema", derive(schemars::JsonSchema))]
pub struct Observation {
    pub header: Header,
    pub camera: CameraId,
    /// When the frame was captured (ns since the Unix epoch); `header.stamp_ns` is when it
    /// was published, after extraction and fitting.
    pub capture_stamp_ns: u64,
    /// False when the object is fully hidden or the mask is too small to trust. An unusable
    /// observation carries no points and no features, and nobody may act on it.
    pub usable: bool,
    /// The fused ordered points c_k in `frame`, metres.
    pub points: Vec<[f64; 3]>,
    /// The frame of `points`.
    pub frame: Frame,
    /// Per point: seen in this frame (true) or filled in from a prior (false).
    pub visible: Vec<bool>,
    pub filled_from: FilledFrom,
    pub feature_spec: FeatureSpecRef,
    /// The feature vector s_k.
    pub features: Vec<f64>,
}

impl Observation {
    /// Fraction of points seen in this frame.
    pub fn visible_fraction(&self) -> f64 {
        if self.visible.is_empty() {
            return 0.0;
        }
        self.visible.iter().filter(|v| **v).count() as f64 / self.visible.len() as f64
    }
}

impl Validate for Observation {
    fn validate(&self) -> Result<(), DecodeError> {
        crate::limits::check_len("points", self.points.len(), MAX_POINTS)?;
        crate::limits::check_len("features", self.features.len(), MAX_FEATURES)?;
        crate::limits::check_dim("visible", self.points.len(), self.visible.len())?;
        if self.usable {
            crate::limits::check_dim(
                "features",
                self.feature_spec.dim as usize,
                self.features.len(),
            )?;
            if self.points.is_empty() {
                return Err(DecodeError::BadValue {
                    field: "points",
                    reason: "a usable observation has no points".into(),
                });
            }
        } else if !self.features.is_empty() || !self.points.is_empty() {
            return Err(DecodeError::BadValue {
                field: "usable",
                reason: "an unusable observation must carry no points and no features".into(),
            });
        }
        crate::limits::check_points("points", &self.points)?;
        crate::limits::check_finite("features", &self.features)
    }
}

impl Message for Observation {
    const KIND: MessageKind = MessageKind::Observation;
    fn header(&self) -> &Header {
        &self.header
    }
}
