//! Universal Robots Real-Time Data Exchange (RTDE), protocol version 2.
//!
//! - [`wire`]: the byte layout, no I/O;
//! - [`client`]: a synchronous session (handshake, stream, inputs);
//! - [`driver`]: the [`RobotDriver`](crate::RobotDriver) with reconnect;
//! - [`dashboard`]: the Dashboard Server and the secondary interface, to power the arm on,
//!   release its brakes, start the URScript program and read the safety state;
//! - [`teach`]: the workspace box from the TCP positions of an arm moved by hand.

pub mod client;
pub mod dashboard;
pub mod urscript;
pub mod driver;
pub mod teach;
pub mod wire;

pub use client::{RtdeClient, UrState};
pub use driver::{LinkStats, UrRtdeDriver};
pub use wire::ControllerVersion;
