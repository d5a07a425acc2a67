//! Predictor → camera edge (and planner, for logging): the shape predicted one tick ahead.

use serde::{Deserialize, Serialize};

use crate::codec::{Message, Validate};
use crate::error::DecodeError;
use crate::header::{Header, MessageKind};
use crate::ids::ModelId;
use crate::limits::MAX_POINTS;

/// ĉ_{k+1}, made from c_k, r_k and u_k before frame k+1 arrives.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "schema", derive(schemars::JsonSchema))]
pub struct Prediction {
    pub header: Header,
    /// The tick this prediction is for (k+1).
    pub for_seq: u64,
    /// The observation tick it was made from (k).
    pub from_seq: u64,
    pub model: ModelId,
    /// Predicted ordered points in `frame`, metres.
    pub points: Vec<[f64; 3]>,
    /// The frame of `points` (the observations').
    pub frame: crate::messages::Frame,
    /// Time from the last input arriving to the prediction being published.
    pub latency_us: u64,
}

impl Validate for Prediction {
    fn validate(&self) -> Result<(), DecodeError> {
        crate::limits::check_len("points", self.points.len(), MAX_POINTS)?;
        if self.points.is_empty() {
            return Err(DecodeError::BadValue {
                field: "points",
                reason: "a prediction has no points".into(),
            });
        }
        if self.for_seq != self.from_seq.wrapping_add(1) {
            return Err(DecodeError::BadValue {
                field: "for_seq",
                reason: format!(
                    "a one-step prediction from tick {} must be for tick {}, not {}",
                    self.from_seq,
                    self.from_seq.wrapping_add(1),
                    self.for_seq
                ),
            });
        }
        crate::limits::check_points("points", &self.points)
    }
}

impl Message for Prediction {
    const KIND: MessageKind = MessageKind::Prediction;
    fn header(&self) -> &Header {
        &self.header
    }
}
