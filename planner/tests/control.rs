//! ControlCore: fallback, rejection, blind stop, termination and closed loops.
#![allow(non_snake_case)]

mod common;

use std::time::Duration;

use common::{NonlinearPlant, rng};
use nalgebra::{DVector, Vector3};
use shapeservo_planner::{
    Clock, ControlCore, EstimatorConfig, ExplorationConfig, FeatureSource, FeedbackKind, Jacobian,
    ManualClock, Observation, Phase, PlannerConfig, RtmConfig, TickInput, TickOutput,
};

const DT: f64 = 0.1;

fn config() -> PlannerConfig {
    let mut c = PlannerConfig::default();
    c.control.done_threshold = 1e-3;
    c.mpc.solver_time_limit_s = Some(1.0);
    c
}

struct Rig {
    plant: NonlinearPlant,
    clock: ManualClock,
    core: ControlCore<ManualClock>,
    r: Vector3<f64>,
    target: DVector<f64>,
}

impl Rig {
    fn new(config: PlannerConfig, j0: Option<Jacobian>, seed: u64) -> Self {
        let plant = NonlinearPlant::new(&mut rng(seed), 12);
        let clock = ManualClock::new();
        let core = ControlCore::new(config, 12, clock.clone(), j0).unwrap();
        // A demonstrated, hence reachable, target.
        let target = plant.features(&(plant.r0 + Vector3::new(0.02, -0.015, 0.01)));
        let r = plant.r0;
        Self {
            plant,
            clock,
            core,
            r,
            target,
        }
    }

    fn with_true_jacobian(config: PlannerConfig, seed: u64) -> Self {
        let plant = NonlinearPlant::new(&mut rng(seed), 12);
        let j0 = plant.jacobian(&plant.r0);
        Self::new(config, Some(j0), seed)
    }

    fn observation(&self, source: FeatureSource) -> Observation {
        Observation {
            features: self.plant.features(&self.r),
            captured_at: self.clock.now(),
            source,
        }
    }

    /// One tick with `obs`; applies the command and advances time.
    fn step(&mut self, obs: Option<&Observation>) -> TickOutput {
        let out = self.core.tick(&TickInput {
            observation: obs,
            robot_position: self.r,
            target: &self.target,
            predictor_alive: true,
        });
        assert!(
            out.command
                .velocity_mps
                .iter()
                .all(|v| v.is_finite() && v.abs() <= 0.01 + 1e-12)
        );
        assert!(out.command.valid_until > self.clock.now());
        self.r += out.command.velocity_mps * DT;
        self.clock.advance(Duration::from_secs_f64(DT));
        out
    }

    fn step_visible(&mut self) -> TickOutput {
        let obs = self.observation(FeatureSource::FullyVisible);
        self.step(Some(&obs))
    }

    fn error(&self) -> f64 {
        (&self.target - self.plant.features(&self.r)).norm()
    }
}

#[test]
fn missing_late_stale_repeated_and_orphaned_observations_fall_back_within_one_tick() {
    let mut rig = Rig::with_true_jacobian(config(), 1);
    for _ in 0..3 {
        let out = rig.step_visible();
        assert_eq!(out.status.feedback, FeedbackKind::Observed);
        assert!(!out.status.fallback);
    }
    let cases: Vec<(Option<Observation>, bool, FeedbackKind)> = vec![
        (None, true, FeedbackKind::DeadReckonedMissing),
        (
            Some(Observation {
                captured_at: rig.clock.now().saturating_sub(Duration::from_millis(400)),
                ..rig.observation(FeatureSource::FullyVisible)
            }),
            true,
            FeedbackKind::DeadReckonedLate,
        ),
        (
            Some(rig.observation(FeatureSource::FilledFromStaleHold)),
            true,
            FeedbackKind::DeadReckonedStaleHold,
        ),
        (
            Some(rig.observation(FeatureSource::FilledFromFreshPrediction)),
            false,
            FeedbackKind::DeadReckonedPredictorDown,
        ),
    ];
    for (obs, alive, expected) in cases {
        let r_before = rig.r;
        let (s_prev, r_prev) = {
            let out = rig.step_visible();
            (DVector::from_vec(out.log.s.clone()), r_before)
        };
        // Timestamps of the scripted observation refer to the tick before; restamp.
        let obs = obs.map(|o| Observation {
            captured_at: if expected == FeedbackKind::DeadReckonedLate {
                rig.clock.now().saturating_sub(Duration::from_millis(400))
            } else {
                rig.clock.now()
            },
            ..o
        });
        let J_mid = rig.core.jacobian().unwrap().clone();
        let out = rig.core.tick(&TickInput {
            observation: obs.as_ref(),
            robot_position: rig.r,
            target: &rig.target,
            predictor_alive: alive,
        });
        assert_eq!(out.status.feedback, expected);
        assert!(out.status.fallback);
        assert_eq!(out.status.phase, Phase::Servoing);
        assert!(out.command.velocity_mps.iter().all(|v| v.is_finite()));
        // ŝ_k = s_{k−1} + Ĵ_{k−1}·Δr, and no Jacobian update from it.
        let expected_s = &s_prev + &J_mid * (rig.r - r_prev);
        approx::assert_relative_eq!(
            DVector::from_vec(out.log.s.clone()),
            expected_s,
            epsilon = 1e-12
        );
        assert_eq!(rig.core.jacobian().unwrap(), &J_mid);
        assert_eq!(out.status.estimator, None);
        rig.r += out.command.velocity_mps * DT;
        rig.clock.advance(Duration::from_secs_f64(DT));
    }
    // Delivering the same frame twice: the second is not new information.
    let obs = rig.observation(FeatureSource::FullyVisible);
    let first = rig.step(Some(&obs));
    assert_eq!(first.status.feedback, FeedbackKind::Observed);
    let again = rig.step(Some(&obs));
    assert_eq!(again.status.feedback, FeedbackKind::DeadReckonedRepeated);
    let c = rig.core.counters();
    assert_eq!(c.missing_observations, 1);
    assert_eq!(c.late_observations, 1);
    assert_eq!(c.dead_reckoned, 5);
}

#[test]
fn nan_and_wrong_dimension_features_are_rejected_and_counted() {
    let mut rig = Rig::with_true_jacobian(config(), 2);
    for _ in 0..3 {
        rig.step_visible();
    }
    let J = rig.core.jacobian().unwrap().clone();
    let mut nan = rig.observation(FeatureSource::FullyVisible);
    nan.features[4] = f64::NAN;
    let out = rig.step(Some(&nan));
    assert_eq!(out.status.feedback, FeedbackKind::DeadReckonedRejected);
    assert!(out.status.fallback);
    let short = Observation {
        features: DVector::zeros(11),
        ..rig.observation(FeatureSource::FullyVisible)
    };
    let out = rig.step(Some(&short));
    assert_eq!(out.status.feedback, FeedbackKind::DeadReckonedRejected);
    let inf = Observation {
        features: DVector::from_element(12, f64::INFINITY),
        ..rig.observation(FeatureSource::FullyVisible)
    };
    rig.step(Some(&inf));
    assert_eq!(rig.core.counters().rejected_observations, 3);
    assert_eq!(rig.core.jacobian().unwrap(), &J);
    // Log records stay finite and serialisable.
    let json = serde_json::to_string(&out.log).unwrap();
    assert!(json.contains("\"t1\"") && json.contains("\"t2\""));

    // A non-finite robot position or a wrong-size target gives a zero command.
    let out = rig.core.tick(&TickInput {
        observation: None,
        robot_position: Vector3::new(f64::NAN, 0.0, 0.0),
        target: &rig.target,
        predictor_alive: true,
    });
    assert_eq!(out.command.velocity_mps, Vector3::zeros());
    let short_target = DVector::zeros(3);
    let out = rig.core.tick(&TickInput {
        observation: None,
        robot_position: rig.r,
        target: &short_target,
        predictor_alive: true,
    });
    assert_eq!(out.command.velocity_mps, Vector3::zeros());
    assert_eq!(rig.core.counters().rejected_inputs, 2);
}

#[test]
fn blind_longer_than_the_limit_stops_and_recovers_on_a_real_observation() {
    let mut cfg = config();
    cfg.control.max_blind_s = 0.5;
    let mut rig = Rig::with_true_jacobian(cfg, 3);
    for _ in 0..3 {
        rig.step_visible();
    }
    let mut stopped_at = None;
    for k in 0..10 {
        let out = rig.step(None);
        if out.status.phase == Phase::BlindStop {
            assert_eq!(out.command.velocity_mps, Vector3::zeros());
            stopped_at.get_or_insert(k);
        } else {
            assert!(out.status.fallback);
        }
    }
    // Last capture at t=0.2 s; blind > 0.5 s from t=0.8 s, the 6th blind tick.
    assert_eq!(stopped_at, Some(5));
    assert!(rig.core.counters().blind_stop_ticks >= 4);
    let out = rig.step_visible();
    assert_eq!(out.status.phase, Phase::Servoing);
    assert!(out.command.velocity_mps.norm() > 0.0);
}

#[test]
fn done_holds_still_until_the_target_changes() {
    let mut rig = Rig::with_true_jacobian(config(), 4);
    let mut done_at = None;
    for k in 0..300 {
        let out = rig.step_visible();
        if out.status.phase == Phase::Done {
            done_at = Some(k);
            break;
        }
    }
    assert!(done_at.is_some(), "did not converge, error {}", rig.error());
    let r_done = rig.r;
    for _ in 0..10 {
        let out = rig.step_visible();
        assert_eq!(out.status.phase, Phase::Done);
        assert_eq!(out.command.velocity_mps, Vector3::zeros());
    }
    assert_eq!(rig.r, r_done);
    rig.target = rig
        .plant
        .features(&(rig.plant.r0 - Vector3::new(0.01, 0.0, 0.01)));
    let out = rig.step_visible();
    assert_eq!(out.status.phase, Phase::Servoing);
    assert!(out.command.velocity_mps.norm() > 0.0);
}

/// Done needs `done_after_ticks` fully visible observations under the threshold in a row:
/// without `rest_on_filled`, filled shapes at the target do not count, and a seen shape
/// above it starts over.
#[test]
fn done_needs_consecutive_seen_shapes_under_the_threshold() {
    let mut c = config();
    c.control.done_after_ticks = 3;
    c.control.rest_on_filled = false;
    let mut rig = Rig::with_true_jacobian(c, 4);
    // The arm at the target: every true shape from here on is under the threshold.
    rig.target = rig.plant.features(&rig.r);
    for _ in 0..5 {
        let filled = rig.observation(FeatureSource::FilledFromFreshPrediction);
        assert_eq!(rig.step(Some(&filled)).status.phase, Phase::Servoing, "a filled shape ended the task");
    }
    // Seen shapes: two under the threshold, then one above it, then Done on the third of
    // the next run under it and not before.
    let mut phases = Vec::new();
    for k in 0..40 {
        let mut obs = rig.observation(FeatureSource::FullyVisible);
        if k == 2 {
            obs.features[0] += 2e-3;
        }
        let phase = rig.step(Some(&obs)).status.phase;
        phases.push(phase);
        if phase == Phase::Done {
            break;
        }
    }
    let done = phases.iter().position(|p| *p == Phase::Done).expect("never done");
    assert!(done >= 5, "done after {done} seen shapes, with the count reset at the third: {phases:?}");
}

/// A rig whose arm is at the target (every true shape is under the threshold), stopping
/// after 3 counting shapes and done after 2 more at rest, with `tweak` applied to its
/// configuration.
fn rig_at_target(tweak: impl FnOnce(&mut PlannerConfig)) -> Rig {
    let mut c = config();
    c.control.done_after_ticks = 3;
    c.control.settle_ticks = 2;
    tweak(&mut c);
    let mut rig = Rig::with_true_jacobian(c, 4);
    rig.target = rig.plant.features(&rig.r);
    rig
}

/// [`rig_at_target`] with the defaults, brought to rest on filled shapes (`Confirming`).
fn rig_at_rest_on_filled_shapes() -> Rig {
    let mut rig = rig_at_target(|_| {});
    for _ in 0..8 {
        let filled = rig.observation(FeatureSource::FilledFromFreshPrediction);
        rig.step(Some(&filled));
    }
    assert_eq!(rig.core.phase(), Phase::Confirming);
    rig
}

/// With `rest_on_filled`, filled shapes under the threshold stop the arm, but only seen
/// ones end the task: the core holds still in `Confirming` for as long as the object
/// stays covered, and is done after `settle_ticks` seen shapes at rest under it.
#[test]
fn a_rest_on_filled_shapes_waits_for_seen_ones_to_end_the_task() {
    let mut rig = rig_at_target(|_| {});
    let mut phases = Vec::new();
    for _ in 0..30 {
        let filled = rig.observation(FeatureSource::FilledFromFreshPrediction);
        let out = rig.step(Some(&filled));
        assert_ne!(out.status.phase, Phase::Done, "a filled shape ended the task");
        phases.push(out.status.phase);
        if out.status.phase == Phase::Confirming {
            assert_eq!(out.command.velocity_mps, Vector3::zeros(), "confirming holds still");
        }
    }
    // Three to stop, two at rest: confirming from the fifth filled shape on.
    assert_eq!(phases.iter().position(|p| *p == Phase::Confirming), Some(4), "{phases:?}");
    assert!(phases[4..].iter().all(|p| *p == Phase::Confirming), "{phases:?}");
    let seen = rig.observation(FeatureSource::FullyVisible);
    assert_eq!(rig.step(Some(&seen)).status.phase, Phase::Confirming, "one seen shape is not yet two");
    let seen = rig.observation(FeatureSource::FullyVisible);
    assert_eq!(rig.step(Some(&seen)).status.phase, Phase::Done);
    assert_eq!(rig.core.counters().refuted_rests, 0);
}

/// A rest on filled shapes that a seen one shows over the threshold was the predictor's
/// mistake: the core servos again at once, and counts it.
#[test]
fn a_seen_shape_over_the_threshold_refutes_a_rest_on_filled_shapes() {
    let mut rig = rig_at_rest_on_filled_shapes();
    // The whole object comes into view: it is 3 mm from where the fill had it.
    let mut seen = rig.observation(FeatureSource::FullyVisible);
    seen.features[0] += 3e-3;
    let out = rig.step(Some(&seen));
    assert_eq!(out.status.phase, Phase::Servoing);
    assert!(out.command.velocity_mps.norm() > 0.0, "servoing resumes on the refuting tick");
    assert_eq!(rig.core.counters().refuted_rests, 1);
    assert_eq!(rig.core.counters().settle_resumes, 1);
}

/// Filled shapes end a rest only as many in a row over the threshold as it takes under
/// it to stop (`done_after_ticks`): one, or two, is the predictor's guess or the camera's
/// noise.
#[test]
fn filled_shapes_end_a_rest_only_several_in_a_row() {
    let mut rig = rig_at_rest_on_filled_shapes();
    let over = |rig: &Rig| {
        let mut obs = rig.observation(FeatureSource::FilledFromFreshPrediction);
        obs.features[0] += 3e-3;
        obs
    };
    let mut phases = Vec::new();
    for k in 0..6 {
        // Two over, one under, then three over.
        let obs = if k == 2 { rig.observation(FeatureSource::FilledFromFreshPrediction) } else { over(&rig) };
        let out = rig.step(Some(&obs));
        phases.push(out.status.phase);
        if out.status.phase == Phase::Confirming {
            assert_eq!(out.command.velocity_mps, Vector3::zeros());
        }
    }
    assert_eq!(&phases[..5], &[Phase::Confirming; 5], "{phases:?}");
    assert_eq!(phases[5], Phase::Servoing, "{phases:?}");
    assert_eq!(rig.core.counters().refuted_rests, 0, "filled shapes do not refute a rest");
}

/// A rest on filled shapes that no seen shape confirms within `max_confirming_s` (the
/// object stays partly hidden) ends: the core servos on the filled shapes again, and they
/// do not stop it a second time until a seen shape arrives.
#[test]
fn a_rest_on_filled_shapes_that_stays_unconfirmed_gives_way_to_servoing() {
    let mut rig = rig_at_target(|c| c.control.max_confirming_s = 1.0);
    let mut phases = Vec::new();
    for _ in 0..40 {
        let filled = rig.observation(FeatureSource::FilledFromFreshPrediction);
        phases.push(rig.step(Some(&filled)).status.phase);
    }
    let rested = phases.iter().position(|p| *p == Phase::Confirming).expect("never rested");
    let resumed = phases[rested..].iter().position(|p| *p == Phase::Servoing).map(|k| k + rested).expect("never resumed");
    // 1 s at 10 Hz: the tick after the tenth at rest.
    assert_eq!(resumed - rested, 11, "{phases:?}");
    assert!(phases[resumed..].iter().all(|p| *p == Phase::Servoing), "rested again on filled shapes: {phases:?}");
    assert_eq!(rig.core.counters().expired_rests, 1);
    // Seen shapes end the task as usual: three to stop, two at rest.
    let mut seen_phases = Vec::new();
    for _ in 0..5 {
        seen_phases.push(rig.step_visible().status.phase);
    }
    assert_eq!(seen_phases.last(), Some(&Phase::Done), "{seen_phases:?}");
}

/// Under the threshold while moving is not done: the core holds still (`Settling`) and
/// ends the task only if the error stays under the threshold at rest; a shape at rest
/// above it sends it back to servoing, counted.
#[test]
fn done_needs_the_error_under_the_threshold_at_rest() {
    let mut c = config();
    c.control.done_after_ticks = 3;
    c.control.settle_ticks = 2;
    let mut rig = Rig::with_true_jacobian(c, 4);
    rig.target = rig.plant.features(&rig.r);
    let seen = |rig: &Rig, offset: f64| {
        let mut obs = rig.observation(FeatureSource::FullyVisible);
        obs.features[0] += offset;
        obs
    };
    // Three shapes under the threshold: settling, holding still.
    for _ in 0..3 {
        let obs = seen(&rig, 0.0);
        rig.step(Some(&obs));
    }
    let obs = seen(&rig, 0.0);
    let out = rig.step(Some(&obs));
    assert_eq!(out.status.phase, Phase::Settling);
    assert_eq!(out.command.velocity_mps, Vector3::zeros(), "settling holds still");
    // At rest the shape is over the threshold (as after a tick of braking past it).
    let obs = seen(&rig, 2e-3);
    let out = rig.step(Some(&obs));
    assert_eq!(out.status.phase, Phase::Servoing, "an error over the threshold at rest is not done");
    assert_eq!(rig.core.counters().settle_resumes, 1);
    // Under it again: settling, then done after two shapes at rest.
    let mut phases = Vec::new();
    for _ in 0..8 {
        let obs = seen(&rig, 0.0);
        phases.push(rig.step(Some(&obs)).status.phase);
    }
    let settling = phases.iter().position(|p| *p == Phase::Settling).expect("never settling");
    let done = phases.iter().position(|p| *p == Phase::Done).expect("never done");
    assert_eq!(done, settling + 2, "{phases:?}");
}

/// Closed loop on a smooth nonlinear plant (p = 12) with RTM, starting from a
/// Jacobian 30 % off, with a scripted 1.5 s blind interval while moving.
#[test]
fn closed_loop_converges_on_a_nonlinear_plant_through_a_blind_interval() {
    let plant = NonlinearPlant::new(&mut rng(5), 12);
    let j0 = plant.jacobian(&plant.r0) * 1.3;
    let mut rig = Rig::new(config(), Some(j0), 5);
    let e0 = rig.error();
    let mut done_at = None;
    let mut t1_seen = false;
    for k in 0..400 {
        let out = if (10..25).contains(&k) {
            let out = rig.step(None);
            assert!(out.status.fallback);
            assert_eq!(out.status.phase, Phase::Servoing, "tick {k}");
            out
        } else {
            rig.step_visible()
        };
        t1_seen |= out.log.t1.is_some();
        assert!(out.status.q3.is_some_and(|q| q.is_finite() && q < 1e6));
        if out.status.phase == Phase::Done {
            done_at = Some(k);
            break;
        }
    }
    assert!(t1_seen);
    let Some(k) = done_at else {
        panic!("no convergence: error {} from {e0}", rig.error())
    };
    assert!(rig.error() < 1e-3, "error {}", rig.error());
    assert!(k < 200, "took {k} ticks");
    assert_eq!(rig.core.counters().dead_reckoned, 15);
}

/// Same plant, Ĵ_0 from the exploratory motion, then servoing.
#[test]
fn closed_loop_converges_after_exploration_with_each_estimator() {
    let estimators = [
        EstimatorConfig::Rtm(RtmConfig::default()),
        EstimatorConfig::Broyden(Default::default()),
        EstimatorConfig::Iem(Default::default()),
        EstimatorConfig::Ukf(Default::default()),
    ];
    for estimator in estimators {
        let mut cfg = config();
        cfg.estimator = estimator.clone();
        cfg.exploration = Some(ExplorationConfig {
            step_m: 0.003,
            ..ExplorationConfig::default()
        });
        let mut rig = Rig::new(cfg, None, 6);
        let mut explored = 0;
        let mut done = false;
        for _ in 0..600 {
            let out = rig.step_visible();
            if out.status.phase == Phase::Exploring {
                explored += 1;
            }
            if out.status.phase == Phase::Done {
                done = true;
                break;
            }
        }
        assert!(explored > 10, "{estimator:?}: explored {explored} ticks");
        if matches!(estimator, EstimatorConfig::Iem(_)) {
            // The plain windowed least squares is the baseline that the paper
            // shows going ill-conditioned: MPC moves along nearly straight
            // lines, the window's displacements lose rank and the minimum-norm
            // fit loses columns. It is only required to stay safe here.
            let q3 = rig
                .core
                .jacobian()
                .map(shapeservo_planner::manipulability_q3);
            assert!(
                q3.is_some_and(|q| q > 1e6),
                "iem: done={done} error={:.3e} q3={q3:?}",
                rig.error()
            );
        } else {
            assert!(done, "{estimator:?}: no convergence, error {}", rig.error());
        }
    }
}

#[test]
fn filled_from_a_fresh_prediction_is_used_as_is_and_may_update_the_jacobian() {
    for update_from_filled in [true, false] {
        let mut cfg = config();
        cfg.control.update_jacobian_from_filled = update_from_filled;
        let mut rig = Rig::with_true_jacobian(cfg, 8);
        for _ in 0..3 {
            rig.step_visible();
        }
        let obs = rig.observation(FeatureSource::FilledFromFreshPrediction);
        let out = rig.step(Some(&obs));
        assert_eq!(out.status.feedback, FeedbackKind::Filled);
        assert!(!out.status.fallback);
        assert_eq!(out.log.s, obs.features.as_slice().to_vec());
        assert_eq!(out.status.estimator.is_some(), update_from_filled);
        assert!(out.log.t2.is_some());
    }
}

#[test]
fn control_core_can_move_to_another_thread() {
    fn assert_send<T: Send>() {}
    assert_send::<ControlCore<shapeservo_planner::MonotonicClock>>();
    assert_send::<ControlCore<ManualClock>>();
}
