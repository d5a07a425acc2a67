//! The node's configuration file (`edge-robot.json`).

use std::path::Path;
use std::time::Duration;

use serde::{Deserialize, Serialize};
use shapeservo_protocol::{NodeId, RobotId};

use crate::config::{DriverConfig, EdgeConfig, SafetyConfig};
use crate::error::RobotError;


fn default_robot() -> RobotId {
    // "robot" is the default of the operator CLI's `--robot` too.
    RobotId::new("robot").unwrap_or_else(|_| unreachable!("\"robot\" is a valid id"))
}

fn default_node_id() -> NodeId {
    NodeId::new("edge-robot").unwrap_or_else(|_| unreachable!("\"edge-robot\" is a valid id"))
}

fn default_rate_hz() -> f64 {
    1.0 / shapeservo_protocol::limits::CONTROL_PERIOD_S
}

/// The node's configuration file (`edge-robot.json`): who it is, how fast it
/// ticks, whom it obeys, and the library's safety and driver sections.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NodeConfig {
    /// The robot's id in keys (`shapeservo/{cell}/robot/{robot}/…`).
    #[serde(default = "default_robot")]
    pub robot: RobotId,
    /// This node's id in liveliness tokens and message headers.
    #[serde(default = "default_node_id")]
    pub node_id: NodeId,
    /// Tick rate (Hz). Must equal 1 / `safety.tick_period_s`, because the
    /// governor holds each velocity for exactly one tick.
    #[serde(default = "default_rate_hz")]
    pub rate_hz: f64,
    /// When set, only velocity commands whose `header.sender` is this node
    /// are obeyed; others are counted as unauthorised and dropped.
    #[serde(default)]
    pub allowed_planner: Option<NodeId>,
    /// When set, only this sender may release the emergency stop. Engaging
    /// it is open to every sender: stopping is never access-controlled.
    #[serde(default)]
    pub allowed_operator: Option<NodeId>,
    /// Safety limits of the governor.
    pub safety: SafetyConfig,
    /// Driver selection and settings.
    pub driver: DriverConfig,
}

impl NodeConfig {
    /// Parses JSON and validates it.
    pub fn from_json_str(text: &str) -> Result<Self, RobotError> {
        let config: Self = serde_json::from_str(text)?;
        config.validate()?;
        Ok(config)
    }

    /// Reads, parses and validates a file.
    pub fn from_file(path: &Path) -> Result<Self, RobotError> {
        let text = std::fs::read_to_string(path)
            .map_err(|source| RobotError::ReadFile { path: path.to_owned(), source })?;
        Self::from_json_str(&text)
    }

    /// Checks every value, including the library sections.
    pub fn validate(&self) -> Result<(), RobotError> {
        self.edge_config().validate()?;
        if !self.rate_hz.is_finite() || self.rate_hz <= 0.0 || self.rate_hz > 1000.0 {
            return Err(RobotError::InvalidConfig(format!(
                "rate_hz must be within (0, 1000], got {}",
                self.rate_hz
            )));
        }
        let product = self.rate_hz * self.safety.tick_period_s;
        if (product - 1.0).abs() > 1e-6 {
            return Err(RobotError::InvalidConfig(format!(
                "rate_hz {} does not match safety.tick_period_s {} (expected {} s)",
                self.rate_hz,
                self.safety.tick_period_s,
                1.0 / self.rate_hz
            )));
        }
        if let (Some(planner), Some(sender)) = (&self.allowed_planner, &self.safety.allowed_sender)
            && planner.as_str() != sender
        {
            return Err(RobotError::InvalidConfig(format!(
                "allowed_planner {planner} and safety.allowed_sender {sender} disagree"
            )));
        }
        Ok(())
    }

    /// The safety limits with the node's access control folded in.
    pub fn effective_safety(&self) -> SafetyConfig {
        let mut safety = self.safety.clone();
        if let Some(planner) = &self.allowed_planner {
            safety.allowed_sender = Some(planner.to_string());
        }
        safety
    }

    /// The library's view of this configuration.
    pub fn edge_config(&self) -> EdgeConfig {
        EdgeConfig { safety: self.effective_safety(), driver: self.driver.clone() }
    }

    /// Who may command: `allowed_planner`, or else `safety.allowed_sender`.
    pub(super) fn allowed_sender(&self) -> Option<String> {
        self.effective_safety().allowed_sender
    }

    pub(super) fn tick_period(&self) -> Result<Duration, RobotError> {
        Duration::try_from_secs_f64(self.safety.tick_period_s).map_err(|e| {
            RobotError::InvalidConfig(format!("tick_period_s is not a duration: {e}"))
        })
    }
}
