//! Unscented Kalman filter over the Jacobian's entries, after Qi et al. 2020.
//!
//! Exactly: the state is x = vec(J̃) (column-major, 3p entries) with
//! J̃ = J·displacement_scale_m. Process model: random walk x_k = x_{k-1} + w,
//! w ~ N(0, q·E). Measurement model: Δs = J̃·(Δr / scale) + v, v ~ N(0, r·E).
//! Each update draws 2n+1 scaled sigma points (Van der Merwe: α, β, κ) from
//! the predicted covariance, pushes them through the measurement model and
//! applies the standard UKF gain. A measurement whose normalised innovation
//! νᵀS⁻¹ν exceeds `innovation_gate` is rejected as an outlier. The
//! measurement model is linear in x, so
//! the filter equals a Kalman filter up to rounding; it is kept in unscented
//! form to match the baseline it reproduces.

#![allow(non_snake_case)]

use nalgebra::{DMatrix, DVector, Vector3};

use super::{Jacobian, JacobianEstimator, KeepReason, UpdateReport, check_jacobian};
use crate::config::UkfConfig;
use crate::error::PlannerError;

/// UKF on vec(J).
#[derive(Debug, Clone)]
pub struct Ukf {
    config: UkfConfig,
    jacobian: Jacobian,
    /// State covariance (3p×3p), scaled units.
    P: DMatrix<f64>,
}

impl Ukf {
    /// Starts from `j0` with covariance `initial_variance·E`.
    pub fn new(config: UkfConfig, j0: Jacobian) -> Result<Self, PlannerError> {
        config.validate()?;
        check_jacobian(&j0, j0.nrows())?;
        let n = 3 * j0.nrows();
        let P = DMatrix::identity(n, n) * config.initial_variance;
        Ok(Self {
            config,
            jacobian: j0,
            P,
        })
    }

    /// State covariance, for inspection.
    pub fn covariance(&self) -> &DMatrix<f64> {
        &self.P
    }
}

impl JacobianEstimator for Ukf {
    fn name(&self) -> &'static str {
        "ukf"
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
        let p = self.feature_dim();
        let scale = self.config.displacement_scale_m;
        let u = delta_r / scale;
        let n = 3 * p;
        let nf = n as f64;
        let c = &self.config;
        let lambda = c.alpha * c.alpha * (nf + c.kappa) - nf;
        let spread = nf + lambda;
        let wm0 = lambda / spread;
        let wc0 = wm0 + (1.0 - c.alpha * c.alpha + c.beta);
        let wi = 0.5 / spread;

        // Predict: random walk.
        let x: DVector<f64> = DVector::from_iterator(n, self.jacobian.iter().map(|v| v * scale));
        let mut P_pred = &self.P + DMatrix::identity(n, n) * c.process_variance;
        P_pred = (&P_pred + P_pred.transpose()) * 0.5;
        let Some(chol) = P_pred.clone().cholesky() else {
            return Ok(UpdateReport::kept(KeepReason::NumericalFailure));
        };
        let L = chol.l() * spread.sqrt();

        // Measurement of a state vector: h(x) = J̃(x)·u.
        let h = |state: &DVector<f64>| -> DVector<f64> {
            let mut z = DVector::zeros(p);
            for b in 0..3 {
                z.axpy(u[b], &state.rows(b * p, p), 1.0);
            }
            z
        };
        let z0 = h(&x);
        // Sigma point ±i differs from x by ±L_i, and h is evaluated on it.
        let mut dz_plus = DMatrix::zeros(p, n);
        let mut dz_minus = DMatrix::zeros(p, n);
        for i in 0..n {
            let Li = L.column(i).into_owned();
            dz_plus.set_column(i, &h(&(&x + &Li)));
            dz_minus.set_column(i, &h(&(&x - &Li)));
        }
        let mut z_mean = &z0 * wm0;
        for i in 0..n {
            z_mean += (dz_plus.column(i) + dz_minus.column(i)) * wi;
        }
        let mut S = DMatrix::identity(p, p) * c.measurement_variance;
        let mut Pxz = DMatrix::zeros(n, p);
        let d0 = &z0 - &z_mean;
        S += (&d0 * d0.transpose()) * wc0;
        for i in 0..n {
            let dp = dz_plus.column(i) - &z_mean;
            let dm = dz_minus.column(i) - &z_mean;
            S += (&dp * dp.transpose() + &dm * dm.transpose()) * wi;
            let Li = L.column(i);
            // (χ_i − x) = ±L_i.
            Pxz += (Li * dp.transpose() - Li * dm.transpose()) * wi;
        }
        let Some(S_chol) = S.clone().cholesky() else {
            return Ok(UpdateReport::kept(KeepReason::NumericalFailure));
        };
        let innovation = delta_s - &z_mean;
        let nis = innovation.dot(&S_chol.solve(&innovation));
        if !nis.is_finite() || nis > c.innovation_gate {
            return Ok(UpdateReport::kept(KeepReason::Outlier));
        }
        // K = Pxz S⁻¹ → Kᵀ = S⁻¹ Pxzᵀ.
        let K = S_chol.solve(&Pxz.transpose()).transpose();
        let x_new = &x + &K * innovation;
        let mut P_new = &P_pred - &K * &S * K.transpose();
        P_new = (&P_new + P_new.transpose()) * 0.5;
        if x_new.iter().any(|v| !v.is_finite()) || P_new.iter().any(|v| !v.is_finite()) {
            return Ok(UpdateReport::kept(KeepReason::NumericalFailure));
        }
        self.jacobian = Jacobian::from_iterator(p, x_new.iter().map(|v| v / scale));
        self.P = P_new;
        Ok(UpdateReport::updated(0, false))
    }

    fn reset(&mut self, j0: Jacobian) -> Result<(), PlannerError> {
        check_jacobian(&j0, self.feature_dim())?;
        let n = 3 * j0.nrows();
        self.jacobian = j0;
        self.P = DMatrix::identity(n, n) * self.config.initial_variance;
        Ok(())
    }
}
