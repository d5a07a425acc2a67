//! Robot-side planner of shapeservo: Jacobian estimation (the receding-time
//! model of §V and three baselines), the constrained MPC of §VI solved with
//! Clarabel, and [`ControlCore`], one pure control tick with its local
//! dead-reckoning fallback.
//!
//! Conventions (see README.md):
//! - `u` is the end-effector linear velocity in m/s; one tick of `period_s`
//!   moves the robot by `Δr = u·Δt`.
//! - The deformation Jacobian `J` (p×3) maps a robot displacement in metres to
//!   a feature change: `Δs ≈ J·Δr` (eq. 55 with `u_k` read as a displacement).
//!
//! The math modules (`conditioning`, `config`, `control`, `estimator`,
//! `mpc`) do no I/O and never import a transport. [`node`] maps the wire
//! protocol onto [`ControlCore`] and runs it on Zenoh; the `planner` binary
//! is a thin wrapper around [`node::run_node`].

pub mod conditioning;
pub mod config;
pub mod control;
pub mod error;
pub mod estimator;
pub mod jacobian;
pub mod mpc;
pub mod node;

pub use conditioning::{Conditioning, Q3_CAP, manipulability_q3};
pub use config::{
    BroydenConfig, ControlConfig, EstimatorConfig, ExplorationConfig, IemConfig, MpcConfig,
    MpcFormulation, PlannerConfig, RtmConfig, UkfConfig,
};
pub use control::{
    Clock, Command, ControlCore, Counters, FeatureSource, FeedbackKind, ManualClock,
    MonotonicClock, Observation, Phase, TickInput, TickLog, TickOutput, TickStatus, Timings,
};
pub use error::PlannerError;
pub use estimator::{
    Broyden, Exploration, ExplorationStep, Iem, Jacobian, JacobianEstimator, KeepReason, Rtm, Ukf,
    UpdateOutcome, UpdateReport, build_estimator,
};
pub use mpc::{Mpc, MpcOutcome, MpcSolveStatus, MpcStats};
