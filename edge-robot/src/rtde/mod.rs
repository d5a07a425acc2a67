//! Universal Robots Real-Time Data Exchange (RTDE), protocol version 2.
//!
//! - [`wire`]: the byte layout, no I/O;
//! - [`client`]: a synchronous session (handshake, stream, inputs);
//! - [`driver`]: the [`RobotDriver`](crate::RobotDriver) with reconnect.

pub mod client;
pub mod urscript;
pub mod driver;
pub mod wire;

pub use client::{RtdeClient, UrState};
pub use driver::{LinkStats, UrRtdeDriver};
pub use wire::ControllerVersion;
