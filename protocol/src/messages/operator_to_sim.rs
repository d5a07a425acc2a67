//! Operator or experiment script → the sim world hosted by the robot edge: where the
//! occluder is. For scripted occlusions in demos and experiments; a real cell has no
//! such key.

use serde::{Deserialize, Serialize};

use crate::codec::{Message, Validate};
use crate::error::DecodeError;
use crate::header::{Header, MessageKind};

/// A rectangle facing the camera, world frame.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "schema", derive(schemars::JsonSchema))]
pub struct OccluderRect {
    /// Centre, m.
    pub center_m: [f64; 3],
    pub width_m: f64,
    pub height_m: f64,
}

/// Sets the sim world's occluder from the next tick on: `Some` places it there, `None`
/// hands the occluder back to the scenario's own schedule.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "schema", derive(schemars::JsonSchema))]
pub struct SimOccluder {
    pub header: Header,
    pub occluder: Option<OccluderRect>,
}

impl Validate for SimOccluder {
    fn validate(&self) -> Result<(), DecodeError> {
        let Some(rect) = &self.occluder else { return Ok(()) };
        crate::limits::check_finite("center_m", &rect.center_m)?;
        crate::limits::check_finite("size", &[rect.width_m, rect.height_m])?;
        if !(rect.width_m > 0.0 && rect.height_m > 0.0 && rect.width_m <= 10.0 && rect.height_m <= 10.0) {
            return Err(DecodeError::BadValue {
                field: "occluder",
                reason: format!("width and height must be in (0, 10] m, got {} × {}", rect.width_m, rect.height_m),
            });
        }
        Ok(())
    }
}

impl Message for SimOccluder {
    const KIND: MessageKind = MessageKind::SimOccluder;
    fn header(&self) -> &Header {
        &self.header
    }
}
