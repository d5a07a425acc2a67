//! The whole cell in one process, driven by a manual clock: the one place where a
//! simulated cell is put together.
//!
//! [`Cell::tick`] runs the sim driver behind the robot edge and its safety governor, the
//! virtual camera rendering the world that driver steps, the camera edge's pipeline, a
//! [`Fill`] for what the occluder hides, and the planner's control core: the same library
//! code the node binaries run, without the network. `shapeservo demo --in-process` and the
//! experiments are thin callers of it, so what they measure includes the governor that
//! every deployed robot edge has.
//!
//! Beside the cell: the demonstration of a target ([`demonstrate`]), the occluder's
//! schedule ([`OccluderSchedule`]), the defaults a cell runs with ([`config`]), and the
//! paper's metrics over a run's trace ([`metrics`]). This crate does not link libtorch:
//! the SPN fill lives with its callers.

mod cell;
pub mod config;
mod demonstrate;
mod fill;
pub mod metrics;
mod occluder;

pub use cell::{Cell, CellConfig, FINAL_VIEWS, PLANNER_ID, TickReport};
pub use demonstrate::{Demonstration, demonstrate};
pub use fill::{Fill, FillInput, Hold, Truth};
pub use occluder::OccluderSchedule;
pub use shapeservo_protocol::limits::CONTROL_PERIOD_S;

/// Euclidean distance between two feature vectors (over the shorter length).
pub fn distance(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| (x - y).powi(2)).sum::<f64>().sqrt()
}
