//! One pure control tick: estimator, MPC and the local fallback of DESIGN.md.
//!
//! [`ControlCore::tick`] takes what arrived since the last tick (an
//! observation or none, the robot position, the target) and always returns a
//! command. Time comes from an injected [`Clock`]; observation stamps must be
//! in the same time base.

#![allow(non_snake_case)]

use std::time::Duration;

use nalgebra::{DVector, Vector3};
use serde::{Deserialize, Serialize};

use crate::conditioning::analyse;
use crate::config::PlannerConfig;
use crate::error::{PlannerError, ensure_dim};
use crate::estimator::{
    Exploration, ExplorationStep, Jacobian, JacobianEstimator, UpdateOutcome, build_estimator,
    check_jacobian,
};
use crate::mpc::{Mpc, MpcSolveStatus, MpcStats};

pub use shapeservo_protocol::clock::{Clock, ManualClock, MonotonicClock};

/// Where an observation's features came from (the camera's `filled_from`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum FeatureSource {
    /// Every point was visible.
    FullyVisible,
    /// Occluded points were filled from a prediction that arrived in time.
    FilledFromFreshPrediction,
    /// Occluded points were filled from a stale hold of the last shape.
    FilledFromStaleHold,
}

/// Features of one camera frame.
#[derive(Debug, Clone, PartialEq)]
pub struct Observation {
    /// Feature vector s (length p).
    pub features: DVector<f64>,
    /// Capture time, in the [`Clock`]'s time base.
    pub captured_at: Duration,
    /// How occluded points were filled.
    pub source: FeatureSource,
}

/// What one tick receives.
#[derive(Debug, Clone, Copy)]
pub struct TickInput<'a> {
    /// Newest observation, if any arrived.
    pub observation: Option<&'a Observation>,
    /// Measured end-effector position r_k, robot base frame, m.
    pub robot_position: Vector3<f64>,
    /// Target features s*.
    pub target: &'a DVector<f64>,
    /// Whether the shape predictor is alive.
    pub predictor_alive: bool,
}

/// Operating phase.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum Phase {
    /// No features seen yet; holding still.
    WaitingForFeatures,
    /// Running the exploratory motion for Ĵ_0.
    Exploring,
    /// Servoing towards the target.
    Servoing,
    /// Blind longer than `max_blind_s`: holding still until a real observation.
    BlindStop,
    /// Under the threshold while moving: holding still, to see whether the error stays
    /// under it at rest (then `Done`) or not (then `Servoing` again).
    Settling,
    /// Under the threshold at rest on filled observations (`rest_on_filled`): holding still
    /// until fully visible ones confirm it (then `Done`) or show the error over it (then
    /// `Servoing` again). The task is never done on the predictor's word alone.
    Confirming,
    /// ‖s* − s_k‖ < threshold at rest: holding still until the target changes.
    Done,
    /// The exploration failed: holding still until [`ControlCore::restart`].
    Failed,
}

/// Which features this tick used.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum FeedbackKind {
    /// A fully visible observation.
    Observed,
    /// An observation filled from a fresh prediction.
    Filled,
    /// Dead reckoning: no observation arrived.
    DeadReckonedMissing,
    /// Dead reckoning: the observation was older than `max_observation_age_s`.
    DeadReckonedLate,
    /// Dead reckoning: the same or an older frame was delivered again.
    DeadReckonedRepeated,
    /// Dead reckoning: filled from a stale hold.
    DeadReckonedStaleHold,
    /// Dead reckoning: filled from a prediction while the predictor is not alive.
    DeadReckonedPredictorDown,
    /// Dead reckoning: the observation was rejected (NaN, Inf, wrong size).
    DeadReckonedRejected,
    /// No features at all.
    None,
}

impl FeedbackKind {
    fn is_real(self) -> bool {
        matches!(self, Self::Observed | Self::Filled)
    }
}

/// The velocity command of one tick.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Command {
    /// End-effector velocity, m/s.
    pub velocity_mps: Vector3<f64>,
    /// Valid until this time (clock time base); zero velocity afterwards.
    pub valid_until: Duration,
}

/// Compute time of one tick, seconds (from the injected clock).
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct Timings {
    /// Jacobian estimation.
    pub estimator_s: f64,
    /// MPC build/update and solve.
    pub mpc_s: f64,
    /// The whole tick.
    pub total_s: f64,
}

/// Counters over the life of a [`ControlCore`].
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct Counters {
    /// Ticks run.
    pub ticks: u64,
    /// Ticks with a real (observed or filled) feature vector.
    pub real_observations: u64,
    /// Ticks that used dead reckoning.
    pub dead_reckoned: u64,
    /// Observations rejected for NaN/Inf or a wrong dimension.
    pub rejected_observations: u64,
    /// Ticks whose robot position or target was rejected.
    pub rejected_inputs: u64,
    /// Late observations.
    pub late_observations: u64,
    /// Ticks with no observation.
    pub missing_observations: u64,
    /// Jacobian updates applied.
    pub estimator_updates: u64,
    /// Jacobian updates that kept Ĵ_{k-1}.
    pub estimator_kept: u64,
    /// Updates whose refinement stopped at its iteration or time bound (RTM).
    pub estimator_limit_hits: u64,
    /// Ticks held still because of the blind limit.
    pub blind_stop_ticks: u64,
    /// Ticks whose MPC command was a safe fallback.
    pub mpc_fallbacks: u64,
    /// Settlings whose error at rest was over the threshold, so servoing resumed.
    pub settle_resumes: u64,
    /// Rests on filled observations that a fully visible one showed over the threshold
    /// (`Confirming` back to `Servoing`): the fill had misled the planner. Also counted
    /// in `settle_resumes`.
    #[serde(default)]
    pub refuted_rests: u64,
    /// Rests on filled shapes that no seen shape confirmed within `max_confirming_s`.
    #[serde(default)]
    pub expired_rests: u64,
}

/// Status record of one tick.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TickStatus {
    /// Tick index k.
    pub tick: u64,
    /// Phase after this tick.
    pub phase: Phase,
    /// Features used.
    pub feedback: FeedbackKind,
    /// ‖s* − s_k‖ with the features used, if any.
    pub error_norm: Option<f64>,
    /// Q3 (eq. 39) of the current Ĵ, if one exists.
    pub q3: Option<f64>,
    /// Whether any fallback shaped this tick's command (dead reckoning,
    /// blind stop, rejected input, MPC safe action).
    pub fallback: bool,
    /// Estimator result, if it ran.
    pub estimator: Option<UpdateOutcome>,
    /// MPC result, if it ran.
    pub mpc: Option<MpcSolveStatus>,
    /// Compute time.
    pub timings: Timings,
    /// Lifetime counters.
    pub counters: Counters,
    /// Lifetime MPC counters.
    pub mpc_stats: MpcStats,
}

/// One run-log record per tick (serde).
///
/// T1 and T2 are the Jacobian-estimation metrics of §VII-D, eq. (24):
/// - `t1` = ‖ŝ_k − s_k‖, where ŝ is the open-loop prediction started from the
///   first servoing observation and advanced every tick by ŝ_k = ŝ_{k−1} +
///   Ĵ_{k−1}·Δr_k with the measured displacement; it measures how far the
///   accumulated model drifts from reality.
/// - `t2` = ‖Δs_k − Ĵ_{k−1}·Δr_k‖ between consecutive real observations, the
///   one-step secant error before the update.
///
/// Both are present only on ticks with a real observation (and for t2, a
/// previous real observation).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TickLog {
    /// Tick index k.
    pub tick: u64,
    /// Clock time at the tick, seconds.
    pub time_s: f64,
    /// Phase after the tick.
    pub phase: Phase,
    /// Features used.
    pub feedback: FeedbackKind,
    /// s_k used (observed or dead-reckoned); empty when none.
    pub s: Vec<f64>,
    /// s*.
    pub s_target: Vec<f64>,
    /// Commanded velocity u_k, m/s.
    pub u: [f64; 3],
    /// Robot position r_k, m.
    pub r: [f64; 3],
    /// ‖Ĵ‖_F, zero when no Ĵ yet.
    pub jacobian_norm: f64,
    /// Singular values of Ĵ, descending.
    pub jacobian_singular_values: [f64; 3],
    /// Q3 of Ĵ (eq. 39).
    pub q3: Option<f64>,
    /// §VII-D T1.
    pub t1: Option<f64>,
    /// §VII-D T2.
    pub t2: Option<f64>,
    /// Whether a fallback shaped the command.
    pub fallback: bool,
    /// Estimator result.
    pub estimator: Option<UpdateOutcome>,
    /// MPC result.
    pub mpc: Option<MpcSolveStatus>,
    /// Compute time.
    pub timings: Timings,
}

/// What a tick returns.
#[derive(Debug, Clone, PartialEq)]
pub struct TickOutput {
    /// The command; always present.
    pub command: Command,
    /// Status for monitoring.
    pub status: TickStatus,
    /// Run-log record.
    pub log: TickLog,
}

/// The planner's control core.
pub struct ControlCore<C: Clock> {
    config: PlannerConfig,
    feature_dim: usize,
    clock: C,
    mpc: Mpc,
    estimator: Option<Box<dyn JacobianEstimator>>,
    exploration: Option<Exploration>,
    phase: Phase,
    tick: u64,
    counters: Counters,
    /// (s, r, capture time) of the last real observation.
    last_real: Option<(DVector<f64>, Vector3<f64>, Duration)>,
    /// s_{k−1} used by the previous tick and r_{k−1}.
    previous: Option<(DVector<f64>, Vector3<f64>)>,
    /// Open-loop prediction for T1.
    open_loop: Option<DVector<f64>>,
    target: Option<DVector<f64>>,
    /// Consecutive observations that count for termination (fully visible ones, and
    /// filled ones with `rest_on_filled`) with ‖s* − s‖ under the done threshold.
    ticks_under_threshold: u32,
    /// Consecutive counting observations over the done threshold.
    ticks_over_threshold: u32,
    /// Counting ticks at rest under the threshold while settling, or fully visible ones
    /// while confirming.
    ticks_settled: u32,
    /// When the current `Confirming` began (clock time).
    confirming_since: Option<Duration>,
    /// A rest on filled shapes ran out of time: filled shapes do not count again until a
    /// seen one arrives.
    rest_on_filled_expired: bool,
}

impl<C: Clock> std::fmt::Debug for ControlCore<C> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ControlCore")
            .field("feature_dim", &self.feature_dim)
            .field("phase", &self.phase)
            .field("tick", &self.tick)
            .field("counters", &self.counters)
            .finish()
    }
}

fn secs(d: Duration) -> f64 {
    d.as_secs_f64()
}

impl<C: Clock> ControlCore<C> {
    /// Builds the core for features of length `feature_dim`. With
    /// `initial_jacobian` the core servos at once; without it,
    /// `config.exploration` must be set and the core explores first.
    pub fn new(
        config: PlannerConfig,
        feature_dim: usize,
        clock: C,
        initial_jacobian: Option<Jacobian>,
    ) -> Result<Self, PlannerError> {
        config.validate()?;
        let mpc = Mpc::new(config.mpc.clone(), feature_dim, config.control.period_s)?;
        let estimator = match initial_jacobian {
            Some(j0) => {
                check_jacobian(&j0, feature_dim)?;
                Some(build_estimator(&config.estimator, j0)?)
            }
            None => {
                if config.exploration.is_none() {
                    return Err(PlannerError::InvalidConfig {
                        field: "exploration",
                        reason: "required when no initial Jacobian is given".into(),
                    });
                }
                None
            }
        };
        Ok(Self {
            config,
            feature_dim,
            clock,
            mpc,
            estimator,
            exploration: None,
            phase: Phase::WaitingForFeatures,
            tick: 0,
            counters: Counters::default(),
            last_real: None,
            previous: None,
            open_loop: None,
            target: None,
            ticks_under_threshold: 0,
            ticks_over_threshold: 0,
            ticks_settled: 0,
            confirming_since: None,
            rest_on_filled_expired: false,
        })
    }

    /// Current Ĵ, once one exists.
    pub fn jacobian(&self) -> Option<&Jacobian> {
        self.estimator.as_ref().map(|e| e.jacobian())
    }

    /// Current phase.
    pub fn phase(&self) -> Phase {
        self.phase
    }

    /// Lifetime counters.
    pub fn counters(&self) -> Counters {
        self.counters
    }

    /// Leaves `Failed` (or any phase) and starts over from the next tick,
    /// exploring again if no Ĵ exists.
    pub fn restart(&mut self) {
        self.phase = Phase::WaitingForFeatures;
        self.exploration = None;
        self.previous = None;
        self.last_real = None;
        self.open_loop = None;
    }

    /// Runs tick k. Never fails: every problem maps to a safe command and is
    /// counted in the status.
    pub fn tick(&mut self, input: &TickInput<'_>) -> TickOutput {
        let started = self.clock.now();
        self.counters.ticks += 1;
        let k = self.tick;
        self.tick += 1;
        let cfg = self.config.control.clone();
        let r = input.robot_position;
        let mut fallback = false;
        let mut estimator_outcome = None;
        let mut mpc_status = None;
        let mut timings = Timings::default();
        let mut t1 = None;
        let mut t2 = None;

        let inputs_ok = r.iter().all(|v| v.is_finite())
            && ensure_dim(input.target.len(), self.feature_dim, "target").is_ok()
            && input.target.iter().all(|v| v.is_finite());
        if !inputs_ok {
            self.counters.rejected_inputs += 1;
            tracing::warn!(
                tick = k,
                "rejected robot position or target; commanding zero"
            );
            let feedback = FeedbackKind::None;
            return self.finish(
                k,
                started,
                Vector3::zeros(),
                feedback,
                None,
                r,
                input.target,
                true,
                None,
                None,
                timings,
                None,
                None,
            );
        }

        // Target change leaves Done.
        if self.target.as_ref() != Some(input.target) {
            self.target = Some(input.target.clone());
            self.ticks_under_threshold = 0;
            self.ticks_over_threshold = 0;
            self.rest_on_filled_expired = false;
            if matches!(self.phase, Phase::Done | Phase::Settling | Phase::Confirming) {
                self.phase = Phase::Servoing;
            }
        }

        // Classify the observation.
        let feedback = match input.observation {
            None => {
                self.counters.missing_observations += 1;
                FeedbackKind::DeadReckonedMissing
            }
            Some(obs) => {
                let valid = obs.features.len() == self.feature_dim
                    && obs.features.iter().all(|v| v.is_finite());
                let age = started.saturating_sub(obs.captured_at);
                if !valid {
                    self.counters.rejected_observations += 1;
                    tracing::warn!(tick = k, len = obs.features.len(), "rejected observation");
                    FeedbackKind::DeadReckonedRejected
                } else if secs(age) > cfg.max_observation_age_s {
                    self.counters.late_observations += 1;
                    FeedbackKind::DeadReckonedLate
                } else if self
                    .last_real
                    .as_ref()
                    .is_some_and(|(_, _, t)| obs.captured_at <= *t)
                {
                    FeedbackKind::DeadReckonedRepeated
                } else {
                    match obs.source {
                        FeatureSource::FullyVisible => FeedbackKind::Observed,
                        FeatureSource::FilledFromFreshPrediction if input.predictor_alive => {
                            FeedbackKind::Filled
                        }
                        FeatureSource::FilledFromFreshPrediction => {
                            FeedbackKind::DeadReckonedPredictorDown
                        }
                        FeatureSource::FilledFromStaleHold => FeedbackKind::DeadReckonedStaleHold,
                    }
                }
            }
        };

        // Advance the open-loop prediction used by T1.
        if let (Some(open), Some((_, r_prev)), Some(est)) = (
            self.open_loop.as_mut(),
            self.previous.as_ref(),
            self.estimator.as_ref(),
        ) {
            *open += est.jacobian() * (r - r_prev);
        }

        // Features of this tick: real, or dead reckoning ŝ_k = s_{k−1} + Ĵ_{k−1}Δr.
        let s_k: Option<DVector<f64>> = if feedback.is_real() {
            let Some(obs) = input.observation else {
                return self.finish(
                    k,
                    started,
                    Vector3::zeros(),
                    FeedbackKind::None,
                    None,
                    r,
                    input.target,
                    true,
                    None,
                    None,
                    timings,
                    None,
                    None,
                );
            };
            self.counters.real_observations += 1;
            let s = obs.features.clone();
            let estimator_started = self.clock.now();
            if let (Some((s_prev, r_prev, _)), Some(est)) =
                (self.last_real.as_ref(), self.estimator.as_mut())
            {
                let ds = &s - s_prev;
                let dr = r - r_prev;
                t2 = Some((&ds - est.jacobian() * dr).norm());
                let may_update =
                    feedback == FeedbackKind::Observed || cfg.update_jacobian_from_filled;
                if may_update
                    && matches!(
                        self.phase,
                        Phase::Servoing | Phase::Settling | Phase::Confirming | Phase::Done | Phase::BlindStop
                    )
                {
                    match est.update(&ds, &dr) {
                        Ok(report) => {
                            estimator_outcome = Some(report.outcome);
                            self.counters.estimator_limit_hits += u64::from(report.hit_limit);
                            match report.outcome {
                                UpdateOutcome::Updated => self.counters.estimator_updates += 1,
                                UpdateOutcome::Kept(_) => self.counters.estimator_kept += 1,
                            }
                        }
                        Err(e) => {
                            self.counters.estimator_kept += 1;
                            tracing::warn!(tick = k, error = %e, "estimator rejected a secant pair");
                        }
                    }
                }
            }
            timings.estimator_s = secs(self.clock.now().saturating_sub(estimator_started));
            if let Some(open) = &self.open_loop {
                t1 = Some((open - &s).norm());
            }
            self.last_real = Some((s.clone(), r, obs.captured_at));
            if self.phase == Phase::BlindStop {
                self.phase = Phase::Servoing;
            }
            Some(s)
        } else {
            match (self.previous.as_ref(), self.estimator.as_ref()) {
                (Some((s_prev, r_prev)), Some(est)) => {
                    self.counters.dead_reckoned += 1;
                    fallback = true;
                    Some(s_prev + est.jacobian() * (r - r_prev))
                }
                _ => None,
            }
        };

        // Blind limit: time since the last real capture (or since start).
        let blind_for = match &self.last_real {
            Some((_, _, t)) => started.saturating_sub(*t),
            None => started,
        };
        let blind = !feedback.is_real() && secs(blind_for) > cfg.max_blind_s;

        let Some(s) = s_k else {
            // Nothing to act on: hold still.
            if self.phase == Phase::Servoing && blind {
                self.phase = Phase::BlindStop;
            }
            let fb = if feedback.is_real() {
                feedback
            } else {
                FeedbackKind::None
            };
            return self.finish(
                k,
                started,
                Vector3::zeros(),
                fb,
                None,
                r,
                input.target,
                true,
                None,
                None,
                timings,
                t1,
                t2,
            );
        };

        let mut velocity = Vector3::zeros();
        if self.phase == Phase::WaitingForFeatures {
            if self.estimator.is_some() {
                self.phase = Phase::Servoing;
            } else if let Some(ex_cfg) = self.config.exploration.clone() {
                match Exploration::new(ex_cfg, cfg.period_s, self.feature_dim, r) {
                    Ok(ex) => {
                        self.exploration = Some(ex);
                        self.phase = Phase::Exploring;
                    }
                    Err(e) => {
                        tracing::error!(error = %e, "could not start exploration");
                        self.phase = Phase::Failed;
                    }
                }
            }
        }
        if self.phase == Phase::Exploring {
            let real = if feedback.is_real() { Some(&s) } else { None };
            let step = match self.exploration.as_mut() {
                Some(ex) => ex.step(&r, real),
                None => Err(PlannerError::Exploration("no exploration state".into())),
            };
            match step.and_then(|st| match st {
                ExplorationStep::Move(v) => Ok((Some(v), None)),
                ExplorationStep::Done(j0) => {
                    build_estimator(&self.config.estimator, j0).map(|e| (None, Some(e)))
                }
            }) {
                Ok((Some(v), _)) => velocity = v,
                Ok((None, Some(est))) => {
                    self.estimator = Some(est);
                    self.exploration = None;
                    self.phase = Phase::Servoing;
                }
                Ok((None, None)) => {}
                Err(e) => {
                    tracing::error!(error = %e, "exploration failed; holding still");
                    self.phase = Phase::Failed;
                    fallback = true;
                }
            }
        }

        let error_norm = (input.target - &s).norm();
        self.terminate(feedback, error_norm < cfg.done_threshold, started);
        if matches!(self.phase, Phase::Servoing | Phase::BlindStop) && blind {
            self.phase = Phase::BlindStop;
        }
        if self.phase == Phase::BlindStop {
            self.counters.blind_stop_ticks += 1;
            fallback = true;
        }

        if self.phase == Phase::Servoing {
            if self.open_loop.is_none() && feedback.is_real() {
                self.open_loop = Some(s.clone());
            }
            if let Some(est) = self.estimator.as_ref() {
                let mpc_started = self.clock.now();
                match self.mpc.solve(est.jacobian(), &s, input.target, &r) {
                    Ok(outcome) => {
                        if outcome.status.is_fallback() {
                            self.counters.mpc_fallbacks += 1;
                            fallback = true;
                        }
                        mpc_status = Some(outcome.status);
                        velocity = outcome.velocity;
                    }
                    Err(e) => {
                        // Inputs were validated above; this is a defect, not a runtime case.
                        tracing::error!(error = %e, "MPC rejected its inputs; commanding zero");
                        self.counters.mpc_fallbacks += 1;
                        fallback = true;
                    }
                }
                timings.mpc_s = secs(self.clock.now().saturating_sub(mpc_started));
            }
        }

        self.previous = Some((s.clone(), r));
        self.finish(
            k,
            started,
            velocity,
            feedback,
            Some(s),
            r,
            input.target,
            fallback,
            estimator_outcome,
            mpc_status,
            timings,
            t1,
            t2,
        )
    }

    /// The termination rules (module docs of the planner README): `Servoing` → `Settling`
    /// once `done_after_ticks` counting observations in a row are under the threshold;
    /// `Settling` → `Done` (on a fully visible one) or `Confirming` (on a filled one) after
    /// `settle_ticks` more at rest; `Confirming` → `Done` after `settle_ticks` fully
    /// visible ones at rest under it. A fully visible observation over the threshold at
    /// rest sends the core back to `Servoing`, and so do `done_after_ticks` filled ones in
    /// a row. One noisy frame, or a shape the predictor
    /// filled in, does not end the task; the arm that reaches the threshold at speed
    /// brakes for a tick, so the error that ends it is the one at rest.
    ///
    /// A rest on filled shapes lasts at most `max_confirming_s`: an object that stays
    /// partly hidden (by the occluder, or by the gripper at that pose) is servoed on its filled
    /// shapes again, as without `rest_on_filled`, until a seen shape arrives.
    fn terminate(&mut self, feedback: FeedbackKind, under: bool, now: Duration) {
        let cfg = &self.config.control;
        let seen = feedback == FeedbackKind::Observed;
        if seen {
            self.rest_on_filled_expired = false;
        }
        if self.phase == Phase::Confirming
            && self.confirming_since.is_some_and(|t| secs(now.saturating_sub(t)) > cfg.max_confirming_s)
        {
            tracing::info!(tick = self.tick, "no seen shape confirmed the rest in time; servoing on filled shapes");
            self.phase = Phase::Servoing;
            self.ticks_under_threshold = 0;
            self.rest_on_filled_expired = true;
            self.counters.expired_rests += 1;
        }
        let counts = seen || (cfg.rest_on_filled && !self.rest_on_filled_expired && feedback == FeedbackKind::Filled);
        if !counts {
            return;
        }
        self.ticks_under_threshold = if under { self.ticks_under_threshold + 1 } else { 0 };
        self.ticks_over_threshold = if under { 0 } else { self.ticks_over_threshold + 1 };
        // A seen shape over the threshold ends a rest at once; filled ones, the predictor's
        // guess on top of the camera's noise, only `done_after_ticks` in a row, as many as
        // it takes under the threshold to stop.
        let resume = !under && (seen || self.ticks_over_threshold >= cfg.done_after_ticks);
        match self.phase {
            Phase::Servoing if self.ticks_under_threshold >= cfg.done_after_ticks => {
                self.phase = Phase::Settling;
                self.ticks_settled = 0;
            }
            Phase::Settling | Phase::Confirming if resume => {
                if self.phase == Phase::Confirming && seen {
                    self.counters.refuted_rests += 1;
                }
                self.phase = Phase::Servoing;
                self.counters.settle_resumes += 1;
            }
            Phase::Settling if under => {
                self.ticks_settled += 1;
                if self.ticks_settled >= cfg.settle_ticks {
                    self.ticks_settled = 0;
                    if seen {
                        self.phase = Phase::Done;
                    } else {
                        self.phase = Phase::Confirming;
                        self.confirming_since = Some(now);
                    }
                }
            }
            Phase::Confirming if seen && under => {
                self.ticks_settled += 1;
                if self.ticks_settled >= cfg.settle_ticks {
                    self.phase = Phase::Done;
                }
            }
            _ => {}
        }
    }

    #[allow(clippy::too_many_arguments)]
    fn finish(
        &mut self,
        k: u64,
        started: Duration,
        velocity: Vector3<f64>,
        feedback: FeedbackKind,
        s: Option<DVector<f64>>,
        r: Vector3<f64>,
        target: &DVector<f64>,
        fallback: bool,
        estimator: Option<UpdateOutcome>,
        mpc: Option<MpcSolveStatus>,
        mut timings: Timings,
        t1: Option<f64>,
        t2: Option<f64>,
    ) -> TickOutput {
        // Last line of defence: a non-finite command is never sent.
        let velocity = if velocity.iter().all(|v| v.is_finite()) {
            velocity
        } else {
            Vector3::zeros()
        };
        let fallback = fallback || self.phase == Phase::Failed;
        let error_norm = s
            .as_ref()
            .filter(|s| s.len() == target.len())
            .map(|s| (target - s).norm());
        let conditioning = self.jacobian().map(analyse);
        let q3 = conditioning.as_ref().map(|c| c.q3);
        let (jacobian_norm, sv) = match (self.jacobian(), &conditioning) {
            (Some(j), Some(c)) => (
                j.norm(),
                [
                    c.singular_values[0],
                    c.singular_values[1],
                    c.singular_values[2],
                ],
            ),
            _ => (0.0, [0.0; 3]),
        };
        timings.total_s = secs(self.clock.now().saturating_sub(started));
        let valid_until = started + Duration::from_secs_f64(self.config.control.command_validity_s);
        let status = TickStatus {
            tick: k,
            phase: self.phase,
            feedback,
            error_norm,
            q3,
            fallback,
            estimator,
            mpc,
            timings,
            counters: self.counters,
            mpc_stats: self.mpc.stats(),
        };
        let finite_or_empty = |v: &[f64]| {
            if v.iter().all(|x| x.is_finite()) {
                v.to_vec()
            } else {
                Vec::new()
            }
        };
        let log = TickLog {
            tick: k,
            time_s: secs(started),
            phase: self.phase,
            feedback,
            s: s.as_ref()
                .map(|s| finite_or_empty(s.as_slice()))
                .unwrap_or_default(),
            s_target: finite_or_empty(target.as_slice()),
            u: [velocity[0], velocity[1], velocity[2]],
            r: if r.iter().all(|v| v.is_finite()) {
                [r[0], r[1], r[2]]
            } else {
                [0.0; 3]
            },
            jacobian_norm,
            jacobian_singular_values: sv,
            q3,
            t1,
            t2,
            fallback,
            estimator,
            mpc,
            timings,
        };
        TickOutput {
            command: Command {
                velocity_mps: velocity,
                valid_until,
            },
            status,
            log,
        }
    }
}
