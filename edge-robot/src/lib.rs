//! Robot edge node core of shapeservo: the only part of the system that
//! moves hardware, so it trusts nobody.
//!
//! - [`RobotDriver`]: read the TCP position, apply a linear velocity for a
//!   tick, stop. Implemented by [`KinematicDriver`] (ideal integrator),
//!   [`SimDriver`] (the `shapeservo-sim` world) and [`rtde::UrRtdeDriver`]
//!   (Universal Robots over RTDE).
//! - [`SafetyGovernor`]: saturation (eq. (38)), workspace (eq. (40)),
//!   acceleration, deadlines, watchdog, emergency stop, access control; pure
//!   and clock-injectable.
//! - [`RobotEdge`]: one tick = latest command → governor → driver → status.
//! - [`node::run_node`]: the node on Zenoh with the `shapeservo-protocol`
//!   messages; the `edge-robot` binary runs it.
//! - `testing` and `fake_controller` (feature `testing`): a protocol-level RTDE server and a
//!   fake controller's Dashboard Server and secondary interface, for tests.
//!
//! See README.md for the safety table and the UR set-up.

pub mod clock;
pub mod config;
pub mod driver;
pub mod edge;
pub mod error;
pub mod governor;
pub mod node;
pub mod rtde;
pub mod sim;
#[cfg(any(test, feature = "testing"))]
pub mod testing;
#[cfg(any(test, feature = "testing"))]
pub mod fake_controller;

pub use clock::{Clock, ManualClock, MonotonicClock};
pub use config::{DriverConfig, EdgeConfig, ReconnectPolicy, RtdeConfig, SafetyConfig, WorkspaceBox};
pub use driver::{KinematicDriver, RobotDriver};
pub use edge::{RobotEdge, RobotStatus};
pub use error::RobotError;
pub use sim::SimDriver;
pub use node::{EdgeDriver, NodeConfig, NodeDriver, NodeExit, run_node};
pub use governor::{
    GovernorOutput, PayloadFault, Rejection, SafetyCounters, SafetyEvent, SafetyGovernor, VelocityCommand,
};
