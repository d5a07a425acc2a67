//! Jacobian estimators behind one trait: the receding-time model of §V and
//! the baselines of §VII-D, plus the exploratory initialisation of Ĵ_0.

use nalgebra::{DVector, Vector3};
use serde::{Deserialize, Serialize};

use crate::config::EstimatorConfig;
use crate::error::{PlannerError, ensure_dim, ensure_finite};

mod broyden;
mod explore;
mod iem;
mod lbfgs;
mod rtm;
mod ukf;

pub use broyden::Broyden;
pub use explore::{Exploration, ExplorationStep};
pub use iem::Iem;
pub use rtm::Rtm;
pub use ukf::Ukf;

pub use crate::jacobian::Jacobian;

/// Why an estimator kept its previous Ĵ.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum KeepReason {
    /// The displacement was below the configured minimum: no information.
    NoMotion,
    /// Not enough samples yet (windowed estimators).
    Warmup,
    /// The stacked displacements had rank zero.
    RankDeficient,
    /// The numerical solve failed or produced a non-finite Ĵ.
    NumericalFailure,
    /// The innovation failed the filter's plausibility gate (UKF).
    Outlier,
}

/// What an update did.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum UpdateOutcome {
    /// Ĵ was replaced.
    Updated,
    /// Ĵ_{k-1} was kept.
    Kept(KeepReason),
}

/// Report of one update.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct UpdateReport {
    /// Replaced or kept.
    pub outcome: UpdateOutcome,
    /// Refinement iterations (RTM), zero for closed-form estimators.
    pub iterations: u32,
    /// Whether an iteration or time bound stopped the refinement.
    pub hit_limit: bool,
}

impl UpdateReport {
    pub(crate) fn kept(reason: KeepReason) -> Self {
        Self {
            outcome: UpdateOutcome::Kept(reason),
            iterations: 0,
            hit_limit: false,
        }
    }
    pub(crate) fn updated(iterations: u32, hit_limit: bool) -> Self {
        Self {
            outcome: UpdateOutcome::Updated,
            iterations,
            hit_limit,
        }
    }
}

/// An online estimator of the deformation Jacobian.
///
/// `update` takes one secant pair: the feature change `delta_s` between two
/// real observations and the robot displacement `delta_r` (m) between them.
/// Bad inputs (wrong size, non-finite) are errors and leave Ĵ unchanged;
/// numerical trouble is reported as [`UpdateOutcome::Kept`]. Ĵ is always
/// finite.
pub trait JacobianEstimator: Send + std::fmt::Debug {
    /// Short name for logs ("rtm", "broyden", "iem", "ukf").
    fn name(&self) -> &'static str;
    /// Feature dimension p.
    fn feature_dim(&self) -> usize;
    /// Current estimate Ĵ_k.
    fn jacobian(&self) -> &Jacobian;
    /// Displacements shorter than this carry no information and are not folded in, m.
    fn min_step_m(&self) -> f64;
    /// Folds in one secant pair that [`update`](Self::update) has checked: both finite,
    /// `delta_s` of length p, `delta_r` at least [`min_step_m`](Self::min_step_m) long.
    fn fold_in(&mut self, delta_s: &DVector<f64>, delta_r: &Vector3<f64>) -> Result<UpdateReport, PlannerError>;
    /// Folds in one secant pair: checks it (wrong size or non-finite is an error), keeps
    /// Ĵ on a displacement below [`min_step_m`](Self::min_step_m), and otherwise hands it
    /// to [`fold_in`](Self::fold_in).
    fn update(&mut self, delta_s: &DVector<f64>, delta_r: &Vector3<f64>) -> Result<UpdateReport, PlannerError> {
        check_pair(self.feature_dim(), delta_s, delta_r)?;
        if delta_r.norm() < self.min_step_m() {
            return Ok(UpdateReport::kept(KeepReason::NoMotion));
        }
        self.fold_in(delta_s, delta_r)
    }
    /// Restarts from `j0`, forgetting all history.
    fn reset(&mut self, j0: Jacobian) -> Result<(), PlannerError>;
}

/// Validates a secant pair.
pub(crate) fn check_pair(
    p: usize,
    delta_s: &DVector<f64>,
    delta_r: &Vector3<f64>,
) -> Result<(), PlannerError> {
    ensure_dim(delta_s.len(), p, "delta_s")?;
    ensure_finite(delta_s.iter(), "delta_s")?;
    ensure_finite(delta_r.iter(), "delta_r")
}

/// Validates an initial Jacobian.
pub(crate) fn check_jacobian(j: &Jacobian, p: usize) -> Result<(), PlannerError> {
    ensure_dim(j.nrows(), p, "jacobian rows")?;
    ensure_finite(j.iter(), "jacobian")
}

/// Builds the estimator named by `config`, starting from `j0`.
pub fn build_estimator(
    config: &EstimatorConfig,
    j0: Jacobian,
) -> Result<Box<dyn JacobianEstimator>, PlannerError> {
    Ok(match config {
        EstimatorConfig::Rtm(c) => Box::new(Rtm::new(c.clone(), j0)?),
        EstimatorConfig::Broyden(c) => Box::new(Broyden::new(c.clone(), j0)?),
        EstimatorConfig::Iem(c) => Box::new(Iem::new(c.clone(), j0)?),
        EstimatorConfig::Ukf(c) => Box::new(Ukf::new(c.clone(), j0)?),
    })
}
