//! Robot edge → planner and predictor: where the end effector is, and what the safety
//! layer did this tick.

use serde::{Deserialize, Serialize};

use crate::codec::{Message, Validate};
use crate::error::DecodeError;
use crate::header::{Header, MessageKind};
use crate::ids::RobotId;

/// Counters of every safety intervention since the robot node started.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "schema", derive(schemars::JsonSchema))]
pub struct SafetyCounters {
    /// Commands cut by the saturation, acceleration or workspace clamp.
    pub clamped: u64,
    /// Commands that arrived past their `valid_until`.
    pub expired: u64,
    /// Commands rejected as malformed (NaN, Inf, wrong dimension, undecodable).
    pub rejected: u64,
    /// Ticks that fell back to zero velocity because no valid command was fresh.
    pub watchdog: u64,
    /// Commands from a sender other than the configured planner.
    pub unauthorised: u64,
    /// Emergency stops engaged.
    pub estops: u64,
}

/// What the safety layer did on one tick.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "schema", derive(schemars::JsonSchema))]
pub enum SafetyEvent {
    Clamped,
    Expired,
    Rejected,
    Watchdog,
    Unauthorised,
    EmergencyStop,
    WorkspaceContact,
}

/// The state of the robot driver.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "schema", derive(schemars::JsonSchema))]
pub enum RobotMode {
    /// Following commands.
    Running,
    /// Holding still: no fresh command.
    Idle,
    /// Latched by an emergency stop until an explicit reset.
    EmergencyStopped,
    /// The driver lost its robot (e.g. RTDE link down); motion is stopped.
    Disconnected,
}

/// The end effector at tick k.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "schema", derive(schemars::JsonSchema))]
pub struct RobotState {
    pub header: Header,
    pub robot: RobotId,
    pub mode: RobotMode,
    /// End-effector position r_k in the robot base frame, metres.
    pub position_m: [f64; 3],
    /// The velocity actually applied during the last tick, after the safety clamps.
    pub applied_velocity_mps: [f64; 3],
    /// Sequence number of the command applied last, if any.
    pub last_command_seq: Option<u64>,
    pub safety: SafetyCounters,
    /// What the safety layer did this tick.
    pub events: Vec<SafetyEvent>,
}

impl Validate for RobotState {
    fn validate(&self) -> Result<(), DecodeError> {
        crate::limits::check_len("events", self.events.len(), 16)?;
        crate::limits::check_finite("position_m", &self.position_m)?;
        crate::limits::check_finite("applied_velocity_mps", &self.applied_velocity_mps)
    }
}

impl Message for RobotState {
    const KIND: MessageKind = MessageKind::RobotState;
    fn header(&self) -> &Header {
        &self.header
    }
}
