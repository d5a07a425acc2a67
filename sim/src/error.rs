//! The one error type of the simulator.

use thiserror::Error;

/// Everything that can go wrong in the simulated world.
#[derive(Debug, Error)]
pub enum SimError {
    /// The scenario JSON could not be parsed (syntax, unknown field, wrong type).
    #[error("scenario JSON: {0}")]
    ScenarioJson(#[from] serde_json::Error),

    /// A scenario value is outside its physical range.
    #[error("invalid scenario: `{field}` {reason}")]
    InvalidScenario {
        /// Dotted path of the offending field, e.g. `object.cable.bending_stiffness_nm2`.
        field: String,
        /// What is wrong with it.
        reason: String,
    },

    /// A call argument was non-finite or out of range (velocity, time step, point count).
    #[error("invalid input: {0}")]
    InvalidInput(String),

    /// The equilibrium solve did not reach the force tolerance. The world keeps
    /// its previous state: a wrong shape is never returned.
    #[error(
        "equilibrium solve did not converge after {iterations} iterations: residual force {residual_n:.3e} N > tolerance {tolerance_n:.3e} N ({reason})"
    )]
    NotConverged {
        /// Iterations spent.
        iterations: usize,
        /// Largest residual force component on a free node, newtons.
        residual_n: f64,
        /// The tolerance it had to reach, newtons.
        tolerance_n: f64,
        /// Why the solver stopped.
        reason: &'static str,
    },

    /// The Hessian could not be factored even after regularisation.
    #[error("Hessian factorisation failed at pivot {pivot} (the free nodes may be unattached)")]
    Factorization {
        /// Index of the failing pivot.
        pivot: usize,
    },

    /// A snapshot does not match the camera's scenario (object kind or node count),
    /// or it holds non-finite values.
    #[error("snapshot does not match the scenario: {0}")]
    SnapshotMismatch(String),

    /// A computed quantity became non-finite; reported instead of propagating NaN.
    #[error("non-finite value in {0}")]
    NonFinite(&'static str),
}
