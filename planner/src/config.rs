//! Configuration, with serde `deny_unknown_fields` and explicit validation.
//!
//! Defaults come from the paper where it gives a value: η = 10 (§VII-D),
//! h = 5 (§VII-F), |u_i| ≤ 0.01 m/s at 10 Hz (§VII-A). The paper gives no
//! values for γ, μ, Υ1, Υ2; ours are documented on each field.

use serde::{Deserialize, Serialize};
use shapeservo_protocol::limits::{CONTROL_PERIOD_S, SATURATION_MPS};

use crate::error::PlannerError;

fn invalid(field: &'static str, reason: impl Into<String>) -> PlannerError {
    PlannerError::InvalidConfig {
        field,
        reason: reason.into(),
    }
}

fn positive(field: &'static str, v: f64) -> Result<(), PlannerError> {
    if v.is_finite() && v > 0.0 {
        Ok(())
    } else {
        Err(invalid(field, format!("must be finite and > 0, got {v}")))
    }
}

fn finite(field: &'static str, v: f64) -> Result<(), PlannerError> {
    if v.is_finite() {
        Ok(())
    } else {
        Err(invalid(field, "must be finite"))
    }
}

/// Receding-time model estimator, eqs. (60), (74), (39), (48).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RtmConfig {
    /// Receding window η of eq. (60). Paper: 10.
    pub window: usize,
    /// Forgetting factor γ ∈ (0, 1] of eq. (60).
    pub forgetting: f64,
    /// Weights μ1, μ2, μ3 of eq. (48); each > 0, summing to 1.
    pub weights: [f64; 3],
    /// Displacement unit in which Q1 and Q2 are written, in metres. Q2 is a
    /// Frobenius norm of a Jacobian change, so its balance with Q1 depends on
    /// the unit of Δr; the default is one saturated tick (0.01 m/s · 0.1 s).
    pub displacement_scale_m: f64,
    /// Divide Q1 and Q2 by ‖Ĵ_{k-1}‖²_F (scaled units) before weighting.
    /// Eq. (48) as written is unit-dependent: Q3 is dimensionless while Q1 and
    /// Q2 scale with the square of the feature unit, so the same μ means
    /// different things for features in metres or millimetres. Normalising
    /// makes μ unit-free. `false` gives eq. (48) literally.
    pub normalise: bool,
    /// Robot displacements shorter than this carry no information about J and
    /// are not used (the estimate is kept), in metres.
    pub min_step_m: f64,
    /// Iteration bound of the refinement after the closed-form start.
    pub max_iterations: u32,
    /// Wall-time bound of one update, in seconds, on top of `max_iterations`. `None`
    /// bounds the update by iterations only, so that its result does not depend on how
    /// busy the machine is (the experiments run so).
    pub max_solve_time_s: Option<f64>,
    /// L-BFGS memory.
    pub lbfgs_memory: usize,
    /// Stop when the gradient norm falls below this (in the scaled units).
    pub gradient_tolerance: f64,
    /// Stop once a step lowers Q by less than this fraction of Q.
    pub relative_decrease: f64,
}

impl Default for RtmConfig {
    fn default() -> Self {
        Self {
            window: 10,
            forgetting: 0.95,
            // Not the caption of Fig. 23's (0.8, 0.1, 0.1): see the planner's README.
            weights: [0.9, 0.0999, 0.0001],
            displacement_scale_m: 0.001,
            normalise: true,
            min_step_m: 1e-5,
            max_iterations: 40,
            max_solve_time_s: Some(0.002),
            lbfgs_memory: 6,
            gradient_tolerance: 1e-9,
            relative_decrease: 1e-10,
        }
    }
}

impl RtmConfig {
    /// Checks every field.
    pub fn validate(&self) -> Result<(), PlannerError> {
        if self.window == 0 || self.window > 10_000 {
            return Err(invalid("rtm.window", "must be in 1..=10000"));
        }
        if !(self.forgetting > 0.0 && self.forgetting <= 1.0) {
            return Err(invalid("rtm.forgetting", "must be in (0, 1]"));
        }
        for w in self.weights {
            positive("rtm.weights", w)?;
        }
        let sum: f64 = self.weights.iter().sum();
        if (sum - 1.0).abs() > 1e-6 {
            return Err(invalid(
                "rtm.weights",
                format!("must sum to 1 (eq. 48), got {sum}"),
            ));
        }
        positive("rtm.displacement_scale_m", self.displacement_scale_m)?;
        if !(self.min_step_m.is_finite() && self.min_step_m >= 0.0) {
            return Err(invalid("rtm.min_step_m", "must be finite and >= 0"));
        }
        if let Some(t) = self.max_solve_time_s {
            positive("rtm.max_solve_time_s", t)?;
        }
        if self.lbfgs_memory == 0 || self.lbfgs_memory > 64 {
            return Err(invalid("rtm.lbfgs_memory", "must be in 1..=64"));
        }
        positive("rtm.gradient_tolerance", self.gradient_tolerance)?;
        if !(self.relative_decrease.is_finite() && self.relative_decrease >= 0.0) {
            return Err(invalid("rtm.relative_decrease", "must be finite and >= 0"));
        }
        Ok(())
    }
}

/// Broyden's rank-one secant update.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct BroydenConfig {
    /// Gain α ∈ (0, 1].
    pub gain: f64,
    /// Displacements shorter than this are skipped, in metres.
    pub min_step_m: f64,
}

impl Default for BroydenConfig {
    fn default() -> Self {
        Self {
            gain: 0.5,
            min_step_m: 1e-5,
        }
    }
}

impl BroydenConfig {
    /// Checks every field.
    pub fn validate(&self) -> Result<(), PlannerError> {
        if !(self.gain > 0.0 && self.gain <= 1.0) {
            return Err(invalid("broyden.gain", "must be in (0, 1]"));
        }
        positive("broyden.min_step_m", self.min_step_m)
    }
}

/// Windowed least squares ("IEM", after Zhu et al. 2021).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct IemConfig {
    /// Number of most recent (Δs, Δr) pairs in the fit.
    pub window: usize,
    /// Fewest pairs before the first fit.
    pub min_samples: usize,
    /// Singular values of the stacked Δr below this fraction of the largest
    /// are treated as zero (pseudo-inverse truncation).
    pub rank_tolerance: f64,
    /// Displacements shorter than this are skipped, in metres.
    pub min_step_m: f64,
    /// Ridge λ towards the previous estimate, in units of `regularisation_step_m`²:
    /// Ĵ = argmin Σ‖Δs_i − JΔr_i‖² + λ·ℓ²·‖J − Ĵ_{k−1}‖²_F. 0 (the default) is the plain
    /// windowed least squares; λ > 0 keeps the directions the window does not excite at
    /// the previous estimate instead of zeroing them.
    pub regularisation: f64,
    /// ℓ, the displacement the ridge is measured in, m (one saturated tick).
    pub regularisation_step_m: f64,
}

impl Default for IemConfig {
    fn default() -> Self {
        Self {
            window: 10,
            min_samples: 3,
            rank_tolerance: 1e-9,
            min_step_m: 1e-5,
            regularisation: 0.0,
            regularisation_step_m: 0.001,
        }
    }
}

impl IemConfig {
    /// Checks every field.
    pub fn validate(&self) -> Result<(), PlannerError> {
        if self.window == 0 || self.window > 10_000 {
            return Err(invalid("iem.window", "must be in 1..=10000"));
        }
        if self.min_samples == 0 || self.min_samples > self.window {
            return Err(invalid("iem.min_samples", "must be in 1..=window"));
        }
        if !(self.rank_tolerance > 0.0 && self.rank_tolerance < 1.0) {
            return Err(invalid("iem.rank_tolerance", "must be in (0, 1)"));
        }
        if !(self.regularisation.is_finite() && self.regularisation >= 0.0) {
            return Err(invalid("iem.regularisation", "must be finite and >= 0"));
        }
        positive("iem.regularisation_step_m", self.regularisation_step_m)?;
        positive("iem.min_step_m", self.min_step_m)
    }
}

/// Unscented Kalman filter over the Jacobian's entries (after Qi et al. 2020).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct UkfConfig {
    /// Initial variance of each Jacobian entry (scaled units).
    pub initial_variance: f64,
    /// Random-walk process-noise variance per tick, per entry.
    pub process_variance: f64,
    /// Measurement-noise variance of each feature change.
    pub measurement_variance: f64,
    /// Sigma-point spread α ∈ (0, 1].
    pub alpha: f64,
    /// Prior-distribution parameter β (2 is optimal for Gaussians).
    pub beta: f64,
    /// Secondary scaling κ.
    pub kappa: f64,
    /// Displacement unit of the state, as in [`RtmConfig::displacement_scale_m`].
    pub displacement_scale_m: f64,
    /// Displacements shorter than this are skipped, in metres.
    pub min_step_m: f64,
    /// Measurements whose normalised innovation νᵀS⁻¹ν exceeds this are
    /// rejected as outliers (a χ²_p variable; the default is very loose).
    pub innovation_gate: f64,
}

impl Default for UkfConfig {
    fn default() -> Self {
        Self {
            initial_variance: 0.1,
            process_variance: 1e-4,
            measurement_variance: 1e-4,
            alpha: 1.0,
            beta: 2.0,
            kappa: 0.0,
            displacement_scale_m: 0.001,
            min_step_m: 1e-5,
            innovation_gate: 1e6,
        }
    }
}

impl UkfConfig {
    /// Checks every field.
    pub fn validate(&self) -> Result<(), PlannerError> {
        positive("ukf.initial_variance", self.initial_variance)?;
        positive("ukf.process_variance", self.process_variance)?;
        positive("ukf.measurement_variance", self.measurement_variance)?;
        if !(self.alpha > 0.0 && self.alpha <= 1.0) {
            return Err(invalid("ukf.alpha", "must be in (0, 1]"));
        }
        if !(self.beta.is_finite() && self.beta >= 0.0) {
            return Err(invalid("ukf.beta", "must be finite and >= 0"));
        }
        if !(self.kappa.is_finite() && self.kappa >= 0.0) {
            return Err(invalid("ukf.kappa", "must be finite and >= 0"));
        }
        positive("ukf.displacement_scale_m", self.displacement_scale_m)?;
        positive("ukf.min_step_m", self.min_step_m)?;
        positive("ukf.innovation_gate", self.innovation_gate)
    }
}

/// Which Jacobian estimator runs, with its parameters.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum EstimatorConfig {
    /// §V receding-time model.
    Rtm(RtmConfig),
    /// Broyden update.
    Broyden(BroydenConfig),
    /// Windowed least squares.
    Iem(IemConfig),
    /// UKF on the Jacobian entries.
    Ukf(UkfConfig),
}

impl Default for EstimatorConfig {
    fn default() -> Self {
        Self::Rtm(RtmConfig::default())
    }
}

impl EstimatorConfig {
    /// Checks the selected variant.
    pub fn validate(&self) -> Result<(), PlannerError> {
        match self {
            Self::Rtm(c) => c.validate(),
            Self::Broyden(c) => c.validate(),
            Self::Iem(c) => c.validate(),
            Self::Ukf(c) => c.validate(),
        }
    }
}

/// Axis-aligned workspace of eq. (40), robot base frame, metres.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct WorkspaceBounds {
    /// Lower corner r_min.
    pub min_m: [f64; 3],
    /// Upper corner r_max.
    pub max_m: [f64; 3],
}

/// How the QP of eq. (43) is handed to Clarabel. Both give the same ū.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum MpcFormulation {
    /// Eq. (43) as written: variables ū, dense H (3h×3h), C = L_h ⊗ E_3.
    Condensed,
    /// Variables are the cumulative displacements d_i = Δt·Σ_{j≤i} u_j
    /// (d = Δt·C·ū, a bijection): H becomes block-tridiagonal, the
    /// workspace rows become bounds on d and the saturation rows become
    /// differences, so the KKT system is banded.
    #[default]
    Banded,
}

/// MPC of §VI, eqs. (31)–(46).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct MpcConfig {
    /// Horizon h. Paper: 5 and 15.
    pub horizon: usize,
    /// QP formulation handed to Clarabel.
    pub formulation: MpcFormulation,
    /// Υ1 = feature_weight · E_{ph} (eq. 37).
    pub feature_weight: f64,
    /// Υ2 = input_weight · E_{3h}, on u in m/s (eq. 37).
    pub input_weight: f64,
    /// Lower saturation ū_min per axis, m/s (eq. 38).
    pub velocity_min_mps: [f64; 3],
    /// Upper saturation ū_max per axis, m/s (eq. 38). Paper: 0.01.
    pub velocity_max_mps: [f64; 3],
    /// Workspace bounds (eqs. 40–42); none means no workspace rows.
    pub workspace: Option<WorkspaceBounds>,
    /// Clarabel time limit per solve, seconds, on top of `solver_max_iterations`. `None`
    /// bounds a solve by iterations only, so that its result does not depend on how busy
    /// the machine is (the experiments run so).
    pub solver_time_limit_s: Option<f64>,
    /// Clarabel iteration limit per solve.
    pub solver_max_iterations: u32,
    /// Clarabel's gap and feasibility tolerances (tol_gap_abs, tol_gap_rel,
    /// tol_feas), on the QP scaled so that ū/velocity bound is of order one.
    pub solver_tolerance: f64,
}

impl Default for MpcConfig {
    fn default() -> Self {
        Self {
            horizon: 5,
            formulation: MpcFormulation::Banded,
            feature_weight: 1.0,
            input_weight: 1e-4,
            velocity_min_mps: [-SATURATION_MPS; 3],
            velocity_max_mps: [SATURATION_MPS; 3],
            workspace: None,
            solver_time_limit_s: Some(0.02),
            solver_max_iterations: 100,
            solver_tolerance: 1e-8,
        }
    }
}

impl MpcConfig {
    /// Checks every field.
    pub fn validate(&self) -> Result<(), PlannerError> {
        if self.horizon == 0 || self.horizon > 200 {
            return Err(invalid("mpc.horizon", "must be in 1..=200"));
        }
        positive("mpc.feature_weight", self.feature_weight)?;
        positive("mpc.input_weight", self.input_weight)?;
        for i in 0..3 {
            finite("mpc.velocity_min_mps", self.velocity_min_mps[i])?;
            finite("mpc.velocity_max_mps", self.velocity_max_mps[i])?;
            // Zero must be feasible so that holding still is always a valid action.
            if !(self.velocity_min_mps[i] <= 0.0 && self.velocity_max_mps[i] >= 0.0) {
                return Err(invalid(
                    "mpc.velocity_min_mps",
                    "need min <= 0 <= max on every axis",
                ));
            }
            if self.velocity_min_mps[i] >= self.velocity_max_mps[i] {
                return Err(invalid(
                    "mpc.velocity_max_mps",
                    "must exceed velocity_min_mps",
                ));
            }
        }
        if let Some(ws) = &self.workspace {
            for i in 0..3 {
                finite("mpc.workspace.min_m", ws.min_m[i])?;
                finite("mpc.workspace.max_m", ws.max_m[i])?;
                if ws.min_m[i] >= ws.max_m[i] {
                    return Err(invalid(
                        "mpc.workspace",
                        "min_m must be below max_m on every axis",
                    ));
                }
            }
        }
        if let Some(t) = self.solver_time_limit_s {
            positive("mpc.solver_time_limit_s", t)?;
        }
        if !(self.solver_tolerance > 0.0 && self.solver_tolerance < 1e-2) {
            return Err(invalid("mpc.solver_tolerance", "must be in (0, 1e-2)"));
        }
        if self.solver_max_iterations == 0 {
            return Err(invalid("mpc.solver_max_iterations", "must be >= 1"));
        }
        Ok(())
    }
}

/// Exploratory motion that builds Ĵ_0 by finite differences.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ExplorationConfig {
    /// Excursion along each axis, metres (central differences over ±step).
    pub step_m: f64,
    /// Speed of the exploratory motion, m/s (keep within the saturation).
    pub speed_mps: f64,
    /// A waypoint counts as reached within this distance, metres.
    pub position_tolerance_m: f64,
    /// Near a waypoint the command covers this fraction g of the remaining distance per
    /// tick. g = 1 arrives in one tick on an ideal robot, but a networked robot reports
    /// its position d ticks after the command that moved it, so the error follows
    /// e_{k+1} = e_k − g·e_{k−d}: g = 1 with d = 1 is a limit cycle that never meets the
    /// tolerance. With g = 0.35 the error falls from 2 mm to 0.2 mm in 6, 4, 16 and 42
    /// ticks for d = 0, 1, 2, 3 (spectral radius 0.65, 0.59, 0.85, 0.95). In (0, 1].
    pub approach_gain: f64,
    /// Give up after this many ticks.
    pub max_ticks: u32,
}

impl Default for ExplorationConfig {
    fn default() -> Self {
        Self {
            step_m: 0.005,
            speed_mps: 0.01,
            position_tolerance_m: 2e-4,
            approach_gain: 0.35,
            max_ticks: 600,
        }
    }
}

impl ExplorationConfig {
    /// Checks every field.
    pub fn validate(&self) -> Result<(), PlannerError> {
        positive("exploration.step_m", self.step_m)?;
        positive("exploration.speed_mps", self.speed_mps)?;
        positive(
            "exploration.position_tolerance_m",
            self.position_tolerance_m,
        )?;
        if self.position_tolerance_m >= self.step_m {
            return Err(invalid(
                "exploration.position_tolerance_m",
                "must be below step_m",
            ));
        }
        if !(self.approach_gain.is_finite() && self.approach_gain > 0.0 && self.approach_gain <= 1.0) {
            return Err(invalid("exploration.approach_gain", "must be in (0, 1]"));
        }
        if self.max_ticks == 0 {
            return Err(invalid("exploration.max_ticks", "must be >= 1"));
        }
        Ok(())
    }
}

/// The control tick: timing, fallback and termination.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ControlConfig {
    /// Control period Δt, seconds. Paper: 0.1 (10 Hz).
    pub period_s: f64,
    /// An observation older than this at tick time is late and not used, s.
    pub max_observation_age_s: f64,
    /// Stop the arm after this long without a real observation, seconds.
    pub max_blind_s: f64,
    /// Done when ‖s* − s_k‖ is below this (feature units) ...
    pub done_threshold: f64,
    /// ... on this many counting observations in a row (≥ 1) while servoing (fully
    /// visible ones, and filled ones with `rest_on_filled`): the arm stops (`Settling`) ...
    pub done_after_ticks: u32,
    /// ... and this many more at rest under the threshold end the task. The governor
    /// stops the arm within a tick and the camera sees it a tick later.
    pub settle_ticks: u32,
    /// Whether observations filled from a fresh prediction count towards stopping the
    /// arm. A rest reached on them is `Confirming`: the task is done only once
    /// `settle_ticks` fully visible observations at rest confirm it, and one over the
    /// threshold resumes servoing. Without it the planner servos on filled shapes until
    /// the object is seen whole again.
    pub rest_on_filled: bool,
    /// The longest rest on filled shapes, seconds: an object still not seen whole by then
    /// (a long occlusion, or one the gripper partly covers at this pose) is servoed on
    /// its filled shapes again until a seen shape arrives. Long enough for a hand or a
    /// sheet of cardboard to pass over the object.
    pub max_confirming_s: f64,
    /// How long a command stays valid after its tick, seconds.
    pub command_validity_s: f64,
    /// Whether features filled from a fresh prediction also update the
    /// Jacobian (fully visible ones always do; dead-reckoned ones never do).
    pub update_jacobian_from_filled: bool,
}

impl Default for ControlConfig {
    fn default() -> Self {
        Self {
            period_s: CONTROL_PERIOD_S,
            max_observation_age_s: 0.15,
            max_blind_s: 2.0,
            done_threshold: 0.005,
            done_after_ticks: 3,
            settle_ticks: 2,
            rest_on_filled: true,
            max_confirming_s: 5.0,
            command_validity_s: 0.25,
            update_jacobian_from_filled: true,
        }
    }
}

impl ControlConfig {
    /// Checks every field.
    pub fn validate(&self) -> Result<(), PlannerError> {
        positive("control.period_s", self.period_s)?;
        positive("control.max_observation_age_s", self.max_observation_age_s)?;
        positive("control.max_blind_s", self.max_blind_s)?;
        positive("control.done_threshold", self.done_threshold)?;
        positive("control.max_confirming_s", self.max_confirming_s)?;
        if self.done_after_ticks == 0 {
            return Err(invalid("control.done_after_ticks", "must be at least 1"));
        }
        if self.settle_ticks == 0 {
            return Err(invalid("control.settle_ticks", "must be at least 1"));
        }
        positive("control.command_validity_s", self.command_validity_s)?;
        if self.command_validity_s < self.period_s {
            return Err(invalid(
                "control.command_validity_s",
                "must be at least period_s",
            ));
        }
        Ok(())
    }
}

/// Everything the planner core needs.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(default, deny_unknown_fields)]
pub struct PlannerConfig {
    /// Tick timing, fallback, termination.
    pub control: ControlConfig,
    /// Jacobian estimator.
    pub estimator: EstimatorConfig,
    /// MPC.
    pub mpc: MpcConfig,
    /// Exploratory motion for Ĵ_0; none means Ĵ_0 is supplied by the caller.
    pub exploration: Option<ExplorationConfig>,
}

impl PlannerConfig {
    /// Checks every section and their consistency.
    pub fn validate(&self) -> Result<(), PlannerError> {
        self.control.validate()?;
        self.estimator.validate()?;
        self.mpc.validate()?;
        if let Some(e) = &self.exploration {
            e.validate()?;
            for i in 0..3 {
                if e.speed_mps > self.mpc.velocity_max_mps[i]
                    || -e.speed_mps < self.mpc.velocity_min_mps[i]
                {
                    return Err(invalid(
                        "exploration.speed_mps",
                        "must stay within the MPC saturation bounds",
                    ));
                }
            }
        }
        Ok(())
    }
}
