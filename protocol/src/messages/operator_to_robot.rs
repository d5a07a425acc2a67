//! Operator → robot edge: emergency stop.

use serde::{Deserialize, Serialize};

use crate::codec::{Message, Validate};
use crate::error::DecodeError;
use crate::header::{Header, MessageKind};
use crate::limits::MAX_TEXT;

/// Engages (or, with `engage = false`, releases) the robot edge's emergency-stop latch.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "schema", derive(schemars::JsonSchema))]
pub struct EmergencyStop {
    pub header: Header,
    pub engage: bool,
    pub reason: String,
}

impl Validate for EmergencyStop {
    fn validate(&self) -> Result<(), DecodeError> {
        crate::limits::check_len("reason", self.reason.len(), MAX_TEXT)
    }
}

impl Message for EmergencyStop {
    const KIND: MessageKind = MessageKind::EmergencyStop;
    fn header(&self) -> &Header {
        &self.header
    }
}
