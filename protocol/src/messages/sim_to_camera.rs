//! Sim world (hosted by the robot edge) → sim camera and evaluation: ground truth.

use serde::{Deserialize, Serialize};

use crate::codec::{Message, Validate};
use crate::error::DecodeError;
use crate::header::{Header, MessageKind};
use crate::limits::MAX_POINTS;

/// What kind of object the sim world holds.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "schema", derive(schemars::JsonSchema))]
pub enum SimObject {
    Cable,
    Loop,
    Sheet,
    Plate,
}

/// A snapshot of the simulated world after tick `header.seq`, enough for a remote camera
/// to render exactly the frame an in-process camera would.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "schema", derive(schemars::JsonSchema))]
pub struct WorldState {
    pub header: Header,
    pub object: SimObject,
    /// Simulated time, seconds.
    pub sim_time_s: f64,
    /// The sim's own snapshot encoding (the `sim` crate's `WorldSnapshot`, postcard).
    /// Kept opaque here so the wire protocol does not depend on the simulator.
    pub snapshot: Vec<u8>,
    /// Gripper position in the world frame, metres (duplicated from the snapshot for tools).
    pub gripper_m: [f64; 3],
    /// Ground-truth object nodes in the world frame, metres.
    pub nodes: Vec<[f64; 3]>,
    /// The last step pushed the gripper into a workspace wall.
    pub workspace_violation: bool,
}

impl Validate for WorldState {
    fn validate(&self) -> Result<(), DecodeError> {
        crate::limits::check_len("nodes", self.nodes.len(), MAX_POINTS)?;
        crate::limits::check_len("snapshot", self.snapshot.len(), crate::limits::MAX_MESSAGE_BYTES)?;
        crate::limits::check_finite("sim_time_s", &[self.sim_time_s])?;
        crate::limits::check_finite("gripper_m", &self.gripper_m)?;
        crate::limits::check_points("nodes", &self.nodes)
    }
}

impl Message for WorldState {
    const KIND: MessageKind = MessageKind::WorldState;
    fn header(&self) -> &Header {
        &self.header
    }
}
