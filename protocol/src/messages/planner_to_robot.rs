//! Planner → robot edge (and predictor): the velocity to apply this tick.

use serde::{Deserialize, Serialize};

use crate::codec::{Message, Validate};
use crate::error::DecodeError;
use crate::header::{Header, MessageKind};

/// The end effector's linear velocity u_k for one tick. The robot edge applies it until
/// `valid_until_ns` at the latest, then stops.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "schema", derive(schemars::JsonSchema))]
pub struct VelocityCommand {
    pub header: Header,
    /// u_k in the robot base frame, m/s. The robot moves Δr = u·Δt per tick.
    pub velocity_mps: Vec<f64>,
    /// Wall-clock deadline (ns since the Unix epoch) after which the command is void.
    pub valid_until_ns: u64,
    /// The observation tick this command answers.
    pub observation_seq: u64,
}

impl VelocityCommand {
    /// The velocity as a fixed-size vector. Valid after `validate`.
    pub fn velocity(&self) -> Option<[f64; 3]> {
        <[f64; 3]>::try_from(self.velocity_mps.as_slice()).ok()
    }
}

impl Validate for VelocityCommand {
    fn validate(&self) -> Result<(), DecodeError> {
        // Kept as a Vec on the wire so that a wrong-dimension command from a foreign or
        // buggy publisher is caught and counted, instead of failing as undecodable.
        crate::limits::check_dim("velocity_mps", 3, self.velocity_mps.len())?;
        crate::limits::check_finite("velocity_mps", &self.velocity_mps)
    }
}

impl Message for VelocityCommand {
    const KIND: MessageKind = MessageKind::VelocityCommand;
    fn header(&self) -> &Header {
        &self.header
    }
}
