//! Exploratory motion that initialises Ĵ_0 by finite differences.
//!
//! The gripper visits, from its start r_0, the waypoints
//! r_0 ± step·e_x, r_0, r_0 ± step·e_y, r_0, r_0 ± step·e_z, r_0. At each
//! waypoint it waits for a real observation and records (r, s). Ĵ_0 is the
//! least-squares fit of s ≈ s̄ + J·(r − r̄) over all recorded pairs, which
//! for exact waypoints reduces to central differences per axis and uses the
//! measured r, so tracking error of the robot does not bias the estimate.

#![allow(non_snake_case)]

use nalgebra::{DMatrix, DVector, Matrix3, Vector3};

use super::Jacobian;
use crate::config::ExplorationConfig;
use crate::error::{PlannerError, ensure_dim, ensure_finite};

/// What the exploration asks for this tick.
#[derive(Debug, Clone, PartialEq)]
pub enum ExplorationStep {
    /// Command this velocity (m/s) for one tick.
    Move(Vector3<f64>),
    /// Finished; Ĵ_0 is ready.
    Done(Jacobian),
}

/// State machine of the exploratory motion.
#[derive(Debug, Clone)]
pub struct Exploration {
    config: ExplorationConfig,
    period_s: f64,
    feature_dim: usize,
    waypoints: Vec<Vector3<f64>>,
    next_waypoint: usize,
    samples: Vec<(Vector3<f64>, DVector<f64>)>,
    ticks: u32,
    result: Option<Jacobian>,
}

impl Exploration {
    /// Plans the motion around `start` (robot base frame, m).
    pub fn new(
        config: ExplorationConfig,
        period_s: f64,
        feature_dim: usize,
        start: Vector3<f64>,
    ) -> Result<Self, PlannerError> {
        config.validate()?;
        if !(period_s.is_finite() && period_s > 0.0) {
            return Err(PlannerError::InvalidConfig {
                field: "control.period_s",
                reason: "must be finite and > 0".into(),
            });
        }
        if feature_dim == 0 {
            return Err(PlannerError::Dimension {
                what: "feature_dim",
                expected: 1,
                got: 0,
            });
        }
        ensure_finite(start.iter(), "exploration start")?;
        let mut waypoints = vec![start];
        for axis in 0..3 {
            let mut e = Vector3::zeros();
            e[axis] = config.step_m;
            waypoints.extend([start + e, start - e, start]);
        }
        Ok(Self {
            config,
            period_s,
            feature_dim,
            waypoints,
            next_waypoint: 0,
            samples: Vec::new(),
            ticks: 0,
            result: None,
        })
    }

    /// Fraction of waypoints recorded, in [0, 1].
    pub fn progress(&self) -> f64 {
        self.next_waypoint as f64 / self.waypoints.len() as f64
    }

    /// One tick: the measured position `r` and, when there is one, a real
    /// observation `s` taken at `r`. Returns the velocity to command or Ĵ_0.
    pub fn step(
        &mut self,
        r: &Vector3<f64>,
        s: Option<&DVector<f64>>,
    ) -> Result<ExplorationStep, PlannerError> {
        if let Some(j) = &self.result {
            return Ok(ExplorationStep::Done(j.clone()));
        }
        ensure_finite(r.iter(), "robot position")?;
        if let Some(s) = s {
            ensure_dim(s.len(), self.feature_dim, "features")?;
            ensure_finite(s.iter(), "features")?;
        }
        self.ticks += 1;
        if self.ticks > self.config.max_ticks {
            return Err(PlannerError::Exploration(format!(
                "not finished after {} ticks ({} of {} waypoints)",
                self.config.max_ticks,
                self.next_waypoint,
                self.waypoints.len()
            )));
        }
        let Some(target) = self.waypoints.get(self.next_waypoint).copied() else {
            return self.finish();
        };
        let offset = target - r;
        if offset.norm() <= self.config.position_tolerance_m {
            if let Some(s) = s {
                self.samples.push((*r, s.clone()));
                self.next_waypoint += 1;
                if self.next_waypoint == self.waypoints.len() {
                    return self.finish();
                }
                return Ok(self.move_toward(r));
            }
            // Reached but not yet observed: hold still and wait.
            return Ok(ExplorationStep::Move(Vector3::zeros()));
        }
        Ok(self.move_toward(r))
    }

    fn move_toward(&self, r: &Vector3<f64>) -> ExplorationStep {
        let Some(target) = self.waypoints.get(self.next_waypoint) else {
            return ExplorationStep::Move(Vector3::zeros());
        };
        // Cover `approach_gain` of the remaining distance per tick, never faster than
        // speed_mps per axis (see `ExplorationConfig::approach_gain`).
        let v = (target - r) * (self.config.approach_gain / self.period_s);
        let limit = self.config.speed_mps;
        ExplorationStep::Move(v.map(|c| c.clamp(-limit, limit)))
    }

    fn finish(&mut self) -> Result<ExplorationStep, PlannerError> {
        let n = self.samples.len();
        let p = self.feature_dim;
        let r_mean = self
            .samples
            .iter()
            .fold(Vector3::zeros(), |a, (r, _)| a + r)
            / n as f64;
        let s_mean = self
            .samples
            .iter()
            .fold(DVector::zeros(p), |a, (_, s)| a + s)
            / n as f64;
        let mut R = Matrix3::zeros();
        let mut SR = DMatrix::zeros(p, 3);
        for (r, s) in &self.samples {
            let dr = r - r_mean;
            let ds = s - &s_mean;
            R += dr * dr.transpose();
            SR += &ds * dr.transpose();
        }
        // Normal equations J·R = SR; R is well conditioned when every axis moved.
        let Some(chol) = R.cholesky() else {
            return Err(PlannerError::Exploration(
                "recorded positions do not span all three axes".into(),
            ));
        };
        let R_inv = chol.inverse();
        let J = Jacobian::from_iterator(p, (SR * R_inv).iter().copied());
        if J.iter().any(|v| !v.is_finite()) {
            return Err(PlannerError::Exploration("non-finite Jacobian".into()));
        }
        self.result = Some(J.clone());
        Ok(ExplorationStep::Done(J))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn recovers_a_linear_plant_and_respects_the_speed() {
        let p = 5;
        let J_true = Jacobian::from_fn(p, |i, j| {
            (i as f64 + 1.0) * 10.0 - j as f64 * 7.0 + if i == j { 30.0 } else { 0.0 }
        });
        let s0 = DVector::from_fn(p, |i, _| i as f64);
        let r0 = Vector3::new(0.4, -0.1, 0.3);
        let cfg = ExplorationConfig::default();
        let mut ex = Exploration::new(cfg.clone(), 0.1, p, r0).unwrap();
        let mut r = r0;
        let mut ticks = 0;
        let J = loop {
            ticks += 1;
            assert!(ticks < 1000);
            // Every second tick has no observation.
            let s = s0.clone() + &J_true * (r - r0);
            let obs = if ticks % 2 == 0 { Some(&s) } else { None };
            match ex.step(&r, obs).unwrap() {
                ExplorationStep::Move(v) => {
                    assert!(v.amax() <= cfg.speed_mps + 1e-15);
                    r += v * 0.1;
                }
                ExplorationStep::Done(J) => break J,
            }
        };
        approx::assert_relative_eq!(J, J_true, max_relative = 1e-8);
        assert!((r - r0).norm() < cfg.position_tolerance_m);
    }

    /// A robot whose reported position lags the commands by `delay` ticks, as over a
    /// network. A deadbeat approach (gain 1) rings forever at one tick of delay.
    fn ticks_to_finish(delay: usize, gain: f64) -> Option<u32> {
        let cfg = ExplorationConfig { approach_gain: gain, max_ticks: 2000, ..ExplorationConfig::default() };
        let r0 = Vector3::new(0.7, 0.0, 0.4);
        let mut ex = Exploration::new(cfg, 0.05, 3, r0).unwrap();
        let mut history = vec![r0; delay + 1];
        for tick in 1..=2000 {
            let reported = history[history.len() - 1 - delay];
            let s = DVector::from_column_slice((reported - r0).as_slice());
            match ex.step(&reported, Some(&s)) {
                Ok(ExplorationStep::Move(v)) => {
                    let now = *history.last().unwrap();
                    history.push(now + v * 0.05);
                }
                Ok(ExplorationStep::Done(_)) => return Some(tick),
                Err(_) => return None,
            }
        }
        None
    }

    #[test]
    fn finishes_when_the_reported_position_lags_the_commands() {
        assert_eq!(ticks_to_finish(1, 1.0), None, "a deadbeat approach should ring at one tick of delay");
        for delay in 0..=2 {
            let ticks = ticks_to_finish(delay, ExplorationConfig::default().approach_gain);
            assert!(ticks.is_some_and(|t| t < 400), "delay {delay}: {ticks:?}");
        }
    }

    #[test]
    fn gives_up_after_max_ticks_without_observations() {
        let cfg = ExplorationConfig {
            max_ticks: 20,
            ..ExplorationConfig::default()
        };
        let mut ex = Exploration::new(cfg, 0.1, 3, Vector3::zeros()).unwrap();
        let r = Vector3::zeros();
        let mut last = Ok(ExplorationStep::Move(Vector3::zeros()));
        for _ in 0..21 {
            last = ex.step(&r, None);
        }
        assert!(matches!(last, Err(PlannerError::Exploration(_))));
    }

    #[test]
    fn rejects_bad_features() {
        let mut ex =
            Exploration::new(ExplorationConfig::default(), 0.1, 3, Vector3::zeros()).unwrap();
        let r = Vector3::zeros();
        assert!(ex.step(&r, Some(&DVector::from_element(2, 0.0))).is_err());
        assert!(
            ex.step(&r, Some(&DVector::from_element(3, f64::NAN)))
                .is_err()
        );
    }
}
