//! Broyden's rank-one secant update of the Jacobian.

use nalgebra::{DVector, Vector3};

use super::{Jacobian, JacobianEstimator, KeepReason, UpdateReport, check_jacobian};
use crate::config::BroydenConfig;
use crate::error::PlannerError;

/// Ĵ_k = Ĵ_{k-1} + α·(Δs − Ĵ_{k-1}Δr)·Δrᵀ / (ΔrᵀΔr).
#[derive(Debug, Clone)]
pub struct Broyden {
    config: BroydenConfig,
    jacobian: Jacobian,
}

impl Broyden {
    /// Starts from `j0`.
    pub fn new(config: BroydenConfig, j0: Jacobian) -> Result<Self, PlannerError> {
        config.validate()?;
        check_jacobian(&j0, j0.nrows())?;
        Ok(Self {
            config,
            jacobian: j0,
        })
    }
}

impl JacobianEstimator for Broyden {
    fn name(&self) -> &'static str {
        "broyden"
    }
    fn feature_dim(&self) -> usize {
        self.jacobian.nrows()
    }
    fn jacobian(&self) -> &Jacobian {
        &self.jacobian
    }
    fn min_step_m(&self) -> f64 {
        self.config.min_step_m
    }

    fn fold_in(&mut self, delta_s: &DVector<f64>, delta_r: &Vector3<f64>) -> Result<UpdateReport, PlannerError> {
        let norm_sq = delta_r.norm_squared();
        let innovation = delta_s - &self.jacobian * delta_r;
        let candidate =
            &self.jacobian + (innovation * delta_r.transpose()) * (self.config.gain / norm_sq);
        if candidate.iter().all(|v| v.is_finite()) {
            self.jacobian = candidate;
            Ok(UpdateReport::updated(0, false))
        } else {
            Ok(UpdateReport::kept(KeepReason::NumericalFailure))
        }
    }
    fn reset(&mut self, j0: Jacobian) -> Result<(), PlannerError> {
        check_jacobian(&j0, self.feature_dim())?;
        self.jacobian = j0;
        Ok(())
    }
}
