//! Planner → operator tools: what the control loop is doing.

use serde::{Deserialize, Serialize};

use crate::codec::{Message, Validate};
use crate::error::DecodeError;
use crate::header::{Header, MessageKind};

/// The phase of the control loop.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "schema", derive(schemars::JsonSchema))]
pub enum PlannerState {
    /// Waiting for the first usable observation, robot state or target.
    Waiting,
    /// Exploratory motions to initialise Ĵ_0.
    Exploring,
    /// Closing the loop towards the target.
    Servoing,
    /// ‖s* − s_k‖ is under the threshold; holding still.
    Converged,
    /// Blind for longer than allowed; the arm is stopped until the object is seen again.
    BlindStop,
}

/// Why the planner is not using a fresh observation this tick.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "schema", derive(schemars::JsonSchema))]
pub enum FallbackState {
    /// Fresh observation, fully visible or filled from a fresh prediction.
    None,
    /// No observation arrived before the tick's deadline.
    Missing,
    /// The observation was filled from a stale hold.
    StaleHold,
    /// The observation was unusable (object hidden).
    Unusable,
    /// The predictor's liveliness token is gone.
    PredictorDown,
}

/// Outcome of the tick's MPC solve.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[cfg_attr(feature = "schema", derive(schemars::JsonSchema))]
pub enum SolverOutcome {
    Solved,
    AlmostSolved,
    Infeasible,
    MaxTime,
    MaxIterations,
    NumericalError,
    NotRun,
}

/// One status record per tick.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[cfg_attr(feature = "schema", derive(schemars::JsonSchema))]
pub struct PlannerStatus {
    pub header: Header,
    pub state: PlannerState,
    /// ‖s* − s_k‖, when there is a target and a shape estimate.
    pub error_norm: Option<f64>,
    /// Condition term Q3 = (λmax/λmin of ĴᵀĴ)².
    pub q3: f64,
    pub fallback: FallbackState,
    /// How long the planner has been running on dead reckoning, seconds.
    pub blind_for_s: f64,
    pub solver: SolverOutcome,
    pub solve_time_us: u64,
    pub tick_time_us: u64,
    /// Ticks that sent the documented safe action instead of an MPC solution.
    pub safe_actions: u64,
    /// Observations rejected as invalid.
    pub rejected_observations: u64,
    /// The model serving predictions, when the predictor is alive.
    pub predictor_model: Option<crate::ids::ModelId>,
}

impl Validate for PlannerStatus {
    fn validate(&self) -> Result<(), DecodeError> {
        if let Some(err) = self.error_norm {
            crate::limits::check_finite("error_norm", &[err])?;
        }
        // Q3 is infinite for a rank-deficient Ĵ; that is information, not garbage.
        if self.q3.is_nan() {
            return Err(DecodeError::NonFinite { field: "q3" });
        }
        crate::limits::check_finite("blind_for_s", &[self.blind_for_s])
    }
}

impl Message for PlannerStatus {
    const KIND: MessageKind = MessageKind::PlannerStatus;
    fn header(&self) -> &Header {
        &self.header
    }
}
