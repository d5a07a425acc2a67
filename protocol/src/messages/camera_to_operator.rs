//! Camera edge → operator tools: where the gripper marker is, for hand-eye calibration
//! (`shapeservo calibrate hand-eye`). Asked for by a query on `keys::marker`, whose
//! `frames=N` parameter says over how many frames; the camera edge answers from the frames
//! it takes in after the query arrived (a sim world rendered then can be a tick older), so
//! a tool that waits for the arm to be at rest before asking sees it at rest.

use serde::{Deserialize, Serialize};

use crate::codec::{Message, Validate};
use crate::error::DecodeError;
use crate::header::{Header, MessageKind};
use crate::limits::MAX_TEXT;

/// The camera edge's answer to a marker query.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "schema", derive(schemars::JsonSchema))]
pub struct MarkerReply {
    pub header: Header,
    /// The marker's centre in the camera frame (m), per axis the median over the frames it
    /// was found in; `None` when it was found in none.
    pub position_m: Option<[f64; 3]>,
    /// Frames looked at.
    pub frames: u32,
    /// Frames the marker was found in.
    pub found: u32,
    /// The farthest a frame's centre lay from `position_m` (m): the arm still moving, or
    /// a noisy view.
    pub spread_m: f64,
    /// Why the marker was not found, in the last frame it was missing from; empty otherwise.
    pub message: String,
}

impl Validate for MarkerReply {
    fn validate(&self) -> Result<(), DecodeError> {
        if let Some(p) = &self.position_m {
            crate::limits::check_finite("position_m", p)?;
        }
        crate::limits::check_finite("spread_m", &[self.spread_m])?;
        if self.found > self.frames || (self.found > 0) != self.position_m.is_some() {
            return Err(DecodeError::BadValue {
                field: "found",
                reason: format!("found in {} of {} frames, with a position: {}", self.found, self.frames, self.position_m.is_some()),
            });
        }
        crate::limits::check_len("message", self.message.len(), MAX_TEXT)
    }
}

impl Message for MarkerReply {
    const KIND: MessageKind = MessageKind::MarkerReply;
    fn header(&self) -> &Header {
        &self.header
    }
}
