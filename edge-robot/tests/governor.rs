//! The governor's and the node's safety behaviour, case by case, on the
//! ideal kinematic driver with an injected clock.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

mod common;

use common::{cmd, paper_safety};
use nalgebra::Vector3;
use shapeservo_edge_robot::{
    KinematicDriver, Rejection, RobotEdge, SafetyConfig, SafetyCounters, SafetyEvent, SafetyGovernor,
    VelocityCommand,
};

const DT: f64 = 0.1;

fn t(k: u64) -> f64 {
    k as f64 * DT
}

fn edge(safety: SafetyConfig) -> RobotEdge<KinematicDriver> {
    RobotEdge::new(KinematicDriver::new(Vector3::zeros()).unwrap(), safety).unwrap()
}

#[test]
fn watchdog_stops_motion_within_one_period_after_commands_stop() {
    let safety = paper_safety();
    let wd = safety.watchdog_period_s;
    let mut node = edge(safety);
    let mut last_cmd_time = 0.0;
    for k in 0..60u64 {
        let now = t(k);
        // Commands for 2 s, each valid for 10 s: only the watchdog can stop it.
        let command = (k < 20).then(|| cmd(k, [0.01, -0.01, 0.005], now + 10.0));
        if command.is_some() {
            last_cmd_time = now;
        }
        let status = node.tick(now, command.as_ref());
        let speed = status.velocity_mps.norm();
        if now >= last_cmd_time + wd - 1e-12 {
            assert_eq!(speed, 0.0, "still moving at t={now} after last command at {last_cmd_time}");
        }
        if (1.0..1.9).contains(&now) {
            assert!(speed > 0.0, "should move while fed at t={now}");
        }
    }
    let counters = node.governor().counters();
    assert_eq!(counters.watchdog_trips, 1);
    let r = node.driver().position_m();
    let r_at_stop = r;
    // Nothing moves afterwards.
    for k in 60..80 {
        node.tick(t(k), None);
    }
    assert_eq!(node.driver().position_m(), r_at_stop);
}

#[test]
fn watchdog_trip_is_reported_once_per_silence() {
    let mut g = SafetyGovernor::new(paper_safety()).unwrap();
    let r = Vector3::zeros();
    g.offer(0.0, &cmd(0, [0.01, 0.0, 0.0], 100.0)).unwrap();
    let mut trips = 0;
    for k in 0..20 {
        let out = g.step(t(k), &r);
        trips += out.events.iter().filter(|e| **e == SafetyEvent::WatchdogTrip).count();
    }
    g.offer(t(20), &cmd(1, [0.01, 0.0, 0.0], 100.0)).unwrap();
    for k in 20..40 {
        let out = g.step(t(k), &r);
        trips += out.events.iter().filter(|e| **e == SafetyEvent::WatchdogTrip).count();
    }
    assert_eq!(trips, 2);
    assert_eq!(g.counters().watchdog_trips, 2);
}

#[test]
fn expired_commands_are_not_applied() {
    let mut node = edge(paper_safety());
    // Valid until 0.75 s, resent every tick with the same deadline.
    let valid_until = 0.75;
    for k in 0..15u64 {
        let now = t(k);
        let status = node.tick(now, (now < valid_until).then(|| cmd(k, [0.01, 0.0, 0.0], valid_until)).as_ref());
        if now >= valid_until {
            assert_eq!(status.velocity_mps, Vector3::zeros(), "applied past valid_until at t={now}");
            assert_eq!(status.applied_command_seq, None);
        }
    }
    assert_eq!(node.governor().counters().expired, 1);

    // A command that arrives already expired is refused and never moves.
    let mut g = SafetyGovernor::new(paper_safety()).unwrap();
    assert_eq!(g.offer(5.0, &cmd(1, [0.01, 0.0, 0.0], 4.9)), Err(Rejection::AlreadyExpired));
    assert_eq!(g.offer(5.0, &cmd(2, [0.01, 0.0, 0.0], 5.0)), Err(Rejection::AlreadyExpired));
    let out = g.step(5.0, &Vector3::zeros());
    assert_eq!(out.velocity_mps, Vector3::zeros());
    assert_eq!(g.counters().expired, 2);
    assert_eq!(g.counters().accepted, 0);
}

#[test]
fn speed_is_reduced_ahead_of_a_deadline_so_it_reaches_zero_on_time() {
    let mut g = SafetyGovernor::new(paper_safety()).unwrap();
    let r = Vector3::zeros();
    g.offer(0.0, &cmd(0, [0.01, 0.0, 0.0], 0.35)).unwrap();
    let speeds: Vec<f64> = (0..6).map(|k| g.step(t(k), &r).velocity_mps.x).collect();
    // δ = 0.01 m/s per tick: envelope a·(0.35 − t) = 0.035, 0.025, 0.015, 0.005, 0.
    assert!(speeds[0] <= 0.01 + 1e-12);
    assert!(speeds[3] <= 0.005 + 1e-12, "{speeds:?}");
    assert_eq!(speeds[4], 0.0);
    assert_eq!(speeds[5], 0.0);
    assert!(g.counters().deadline_braking >= 1);
}

#[test]
fn bad_commands_are_rejected_counted_and_never_applied() {
    let mut g = SafetyGovernor::new(paper_safety()).unwrap();
    let r = Vector3::zeros();
    let bad: Vec<(VelocityCommand, Rejection)> = vec![
        (cmd(1, [f64::NAN, 0.0, 0.0], 10.0), Rejection::NonFinite),
        (cmd(2, [0.0, f64::INFINITY, 0.0], 10.0), Rejection::NonFinite),
        (cmd(3, [0.0, 0.0, f64::NEG_INFINITY], 10.0), Rejection::NonFinite),
        (cmd(4, [0.001, 0.0, 0.0], f64::NAN), Rejection::NonFinite),
        (cmd(5, [0.001, 0.0, 0.0], f64::INFINITY), Rejection::NonFinite),
        (
            VelocityCommand { seq: 6, sender: "planner".into(), velocity_mps: vec![0.001, 0.0], valid_until_s: 10.0 },
            Rejection::WrongDimension { got: 2 },
        ),
        (
            VelocityCommand { seq: 7, sender: "planner".into(), velocity_mps: vec![0.0; 4], valid_until_s: 10.0 },
            Rejection::WrongDimension { got: 4 },
        ),
        (
            VelocityCommand { seq: 8, sender: "planner".into(), velocity_mps: vec![], valid_until_s: 10.0 },
            Rejection::WrongDimension { got: 0 },
        ),
    ];
    for (command, why) in &bad {
        assert_eq!(g.offer(0.0, command), Err(*why));
        let out = g.step(0.0, &r);
        assert_eq!(out.velocity_mps, Vector3::zeros());
        assert_eq!(out.applied_seq, None);
    }
    let c = g.counters();
    assert_eq!(c.rejected_non_finite, 5);
    assert_eq!(c.rejected_wrong_dimension, 3);
    assert_eq!(c.rejected(), 8);
    assert_eq!(c.accepted, 0);

    // A bad command does not cancel the good one before it: the last
    // accepted command stays in force until it expires.
    g.offer(0.0, &cmd(9, [0.005, 0.0, 0.0], 10.0)).unwrap();
    let _ = g.offer(0.1, &cmd(10, [f64::NAN, 0.0, 0.0], 10.0));
    let out = g.step(0.1, &r);
    assert_eq!(out.applied_seq, Some(9));
    assert!(out.velocity_mps.x > 0.0);
}

#[test]
fn emergency_stop_latches_until_an_explicit_reset() {
    let mut node = edge(paper_safety());
    for k in 0..10 {
        node.tick(t(k), Some(&cmd(k, [0.01, 0.0, 0.0], t(k) + 1.0)));
    }
    assert!(node.driver().velocity_mps().x > 0.0);
    node.engage_estop().unwrap();
    assert_eq!(node.driver().velocity_mps(), Vector3::zeros());
    let stops_before = node.driver().stop_count();
    let r_stop = node.driver().position_m();
    for k in 10..30 {
        let status = node.tick(t(k), Some(&cmd(k, [0.01, 0.0, 0.0], t(k) + 1.0)));
        assert!(status.estop_engaged);
        assert_eq!(status.velocity_mps, Vector3::zeros());
    }
    assert_eq!(node.driver().position_m(), r_stop, "moved while e-stopped");
    assert!(node.driver().stop_count() >= stops_before + 20, "driver not told to stop each tick");
    let c = node.governor().counters();
    assert_eq!(c.estop_engaged, 1);
    assert_eq!(c.ignored_during_estop, 20);

    node.reset_estop();
    // No command since the reset: no motion.
    let status = node.tick(t(30), None);
    assert!(!status.estop_engaged);
    assert_eq!(status.velocity_mps, Vector3::zeros());
    assert!(status.events.contains(&SafetyEvent::EStopReset));
    // A fresh command ramps from zero.
    let status = node.tick(t(31), Some(&cmd(31, [0.01, 0.0, 0.0], t(31) + 1.0)));
    assert!(status.velocity_mps.x > 0.0 && status.velocity_mps.x <= 0.01 + 1e-12);
}

#[test]
fn access_control_ignores_and_counts_other_senders() {
    let mut safety = paper_safety();
    safety.allowed_sender = Some("planner".into());
    let mut node = edge(safety);
    let mallory = VelocityCommand { seq: 1, sender: "mallory".into(), velocity_mps: vec![0.01, 0.0, 0.0], valid_until_s: 10.0 };
    for k in 0..5 {
        let status = node.tick(t(k), Some(&mallory));
        assert_eq!(status.velocity_mps, Vector3::zeros());
        assert!(status.events.contains(&SafetyEvent::Unauthorised));
    }
    assert_eq!(node.governor().counters().unauthorised, 5);
    // Content checks are not even reached for an unauthorised sender.
    let bad_and_unauthorised = VelocityCommand { velocity_mps: vec![f64::NAN], ..mallory.clone() };
    node.tick(t(5), Some(&bad_and_unauthorised));
    assert_eq!(node.governor().counters().unauthorised, 6);
    assert_eq!(node.governor().counters().rejected(), 0);

    let status = node.tick(t(6), Some(&cmd(2, [0.01, 0.0, 0.0], 10.0)));
    assert!(status.velocity_mps.x > 0.0);
    // Stopping is never subject to access control.
    node.engage_estop().unwrap();
    assert!(node.governor().estop_engaged());

    // Without access control, any sender is accepted.
    let mut open = edge(paper_safety());
    let status = open.tick(0.0, Some(&VelocityCommand { valid_until_s: 1.0, ..mallory }));
    assert!(status.velocity_mps.x > 0.0);
    assert_eq!(open.governor().counters().unauthorised, 0);
}

#[test]
fn saturation_and_acceleration_clamp_adversarial_values() {
    let safety = paper_safety();
    let delta = safety.max_delta_v_mps();
    let mut g = SafetyGovernor::new(safety).unwrap();
    let r = Vector3::zeros();
    g.offer(0.0, &cmd(0, [1e6, -1e6, 3.0], 100.0)).unwrap();
    let first = g.step(0.0, &r).velocity_mps;
    assert!((first.x - delta).abs() < 1e-15 && (first.y + delta).abs() < 1e-15);
    let mut last = first;
    for k in 1..10 {
        g.offer(t(k), &cmd(k, [1e6, -1e6, 3.0], 100.0)).unwrap();
        last = g.step(t(k), &r).velocity_mps;
    }
    assert_eq!(last, Vector3::new(0.01, -0.01, 0.01));
    assert!(g.counters().speed_clamped >= 10);
    assert!(g.counters().accel_limited >= 1);
    // Reversal is rate-limited too.
    g.offer(t(10), &cmd(10, [-0.01, 0.01, -0.01], 100.0)).unwrap();
    let v = g.step(t(10), &r).velocity_mps;
    assert!((v.x - (0.01 - delta)).abs() < 1e-15, "{v:?}");
}

#[test]
fn workspace_cut_stops_at_the_wall_without_crossing_it() {
    let safety = paper_safety();
    let max_x = safety.workspace.max_m[0];
    let delta = safety.max_delta_v_mps();
    let mut node = RobotEdge::new(KinematicDriver::new(Vector3::new(0.09, 0.0, 0.0)).unwrap(), safety).unwrap();
    let mut prev = Vector3::zeros();
    let mut clamped = false;
    for k in 0..400u64 {
        let status = node.tick(t(k), Some(&cmd(k, [0.01, 0.0, 0.0], t(k) + 1.0)));
        let r = node.driver().position_m();
        assert!(r.x <= max_x + 1e-12, "crossed the wall: {}", r.x);
        assert!((status.velocity_mps - prev).amax() <= delta * (1.0 + 1e-9));
        prev = status.velocity_mps;
        clamped |= status.events.contains(&SafetyEvent::WorkspaceClamped);
    }
    let r = node.driver().position_m();
    assert!(max_x - r.x < 1e-4, "stopped {} m short of the wall", max_x - r.x);
    assert!(clamped);
    assert_eq!(node.governor().counters().limit_conflicts, 0);
}

#[test]
fn outside_the_box_only_motion_back_inside_is_allowed() {
    let mut g = SafetyGovernor::new(paper_safety()).unwrap();
    let outside = Vector3::new(0.15, 0.0, 0.0); // beyond max x = 0.1
    g.offer(0.0, &cmd(0, [0.01, 0.0, 0.0], 10.0)).unwrap();
    assert_eq!(g.step(0.0, &outside).velocity_mps.x, 0.0);
    g.offer(0.1, &cmd(1, [-0.01, 0.0, 0.0], 10.0)).unwrap();
    assert!(g.step(0.1, &outside).velocity_mps.x < 0.0);
}

#[test]
fn clock_faults_stop_motion() {
    let mut g = SafetyGovernor::new(paper_safety()).unwrap();
    let r = Vector3::zeros();
    g.offer(1.0, &cmd(0, [0.01, 0.0, 0.0], 10.0)).unwrap();
    assert!(!g.step(1.0, &r).hard_stop);
    let back = g.step(0.5, &r);
    assert!(back.hard_stop && back.velocity_mps == Vector3::zeros());
    assert!(g.step(f64::NAN, &r).hard_stop);
    assert_eq!(g.offer(0.2, &cmd(1, [0.01, 0.0, 0.0], 10.0)), Err(Rejection::ClockFault));
    assert!(g.step(1.1, &Vector3::new(f64::NAN, 0.0, 0.0)).hard_stop);
    assert_eq!(g.counters().clock_faults, 4);
}

#[test]
fn status_and_counters_serialise_to_json() {
    let mut node = edge(paper_safety());
    let status = node.tick(0.0, Some(&cmd(0, [0.01, 0.0, 0.0], 1.0)));
    let json = serde_json::to_string(&status).unwrap();
    assert!(json.contains("\"accepted\":1"), "{json}");
    let back: shapeservo_edge_robot::RobotStatus = serde_json::from_str(&json).unwrap();
    assert_eq!(back, status);
    let c: SafetyCounters = serde_json::from_str(&serde_json::to_string(&status.counters).unwrap()).unwrap();
    assert_eq!(c, status.counters);
}

/// A driver that fails on demand, to check that the node reports faults,
/// stops, and ramps from zero afterwards.
struct FlakyDriver {
    inner: KinematicDriver,
    fail_reads: bool,
    stops: u32,
}

impl shapeservo_edge_robot::RobotDriver for FlakyDriver {
    fn read_position(&mut self) -> Result<Vector3<f64>, shapeservo_edge_robot::RobotError> {
        if self.fail_reads {
            Err(shapeservo_edge_robot::RobotError::Timeout("reading"))
        } else {
            self.inner.read_position()
        }
    }
    fn apply_velocity(&mut self, u: &Vector3<f64>, dt: f64) -> Result<(), shapeservo_edge_robot::RobotError> {
        self.inner.apply_velocity(u, dt)
    }
    fn stop(&mut self) -> Result<(), shapeservo_edge_robot::RobotError> {
        self.stops += 1;
        self.inner.stop()
    }
}

#[test]
fn driver_faults_are_reported_and_motion_ramps_from_zero_afterwards() {
    let safety = paper_safety();
    let delta = safety.max_delta_v_mps();
    let driver = FlakyDriver { inner: KinematicDriver::new(Vector3::zeros()).unwrap(), fail_reads: false, stops: 0 };
    let mut node = RobotEdge::new(driver, safety).unwrap();
    for k in 0..5 {
        node.tick(t(k), Some(&cmd(k, [0.01, 0.0, 0.0], t(k) + 1.0)));
    }
    node.driver_mut().fail_reads = true;
    let status = node.tick(t(5), Some(&cmd(5, [0.01, 0.0, 0.0], t(5) + 1.0)));
    assert!(status.driver_fault.as_deref().is_some_and(|f| f.contains("timed out")));
    assert_eq!(status.position_m, None);
    assert!(status.events.contains(&SafetyEvent::DriverFault));
    assert_eq!(node.driver().stops, 1);
    node.driver_mut().fail_reads = false;
    let status = node.tick(t(6), Some(&cmd(6, [0.01, 0.0, 0.0], t(6) + 1.0)));
    assert!(status.driver_fault.is_none());
    assert!(status.velocity_mps.x <= delta + 1e-15, "resumed at {} instead of ramping", status.velocity_mps.x);
    assert_eq!(status.counters.driver_faults, 1);
}

/// A duplicate, an older or a replayed command never overrides a newer one from the same
/// sender; another sender keeps its own count; after a watchdog period of silence a
/// restarted planner's count from zero is accepted again.
#[test]
fn commands_whose_sequence_number_does_not_advance_are_refused() {
    let mut g = SafetyGovernor::new(paper_safety()).unwrap();
    let r = Vector3::zeros();
    g.offer(0.0, &cmd(5, [0.005, 0.0, 0.0], 10.0)).unwrap();
    assert_eq!(g.offer(0.0, &cmd(5, [0.0, 0.005, 0.0], 10.0)), Err(Rejection::Stale { seq: 5, last: 5 }));
    assert_eq!(g.offer(0.0, &cmd(3, [0.0, 0.0, 0.005], 10.0)), Err(Rejection::Stale { seq: 3, last: 5 }));
    let out = g.step(0.0, &r);
    assert_eq!(out.applied_seq, Some(5), "a stale command replaced the newer one");
    assert!(out.velocity_mps.y == 0.0 && out.velocity_mps.z == 0.0, "a stale command moved the arm: {:?}", out.velocity_mps);
    assert_eq!(g.counters().rejected_stale, 2);
    assert_eq!(g.counters().rejected(), 2);
    g.offer(t(1), &cmd(6, [0.005, 0.0, 0.0], 10.0)).unwrap();
    let other = VelocityCommand { seq: 1, sender: "planner-b".into(), velocity_mps: vec![0.0; 3], valid_until_s: 10.0 };
    g.offer(t(1), &other).unwrap();

    // Silence past the watchdog clears the record: a restarted planner starts at 0.
    let wd = paper_safety().watchdog_period_s;
    let mut k = 1;
    while t(k) < t(1) + wd {
        k += 1;
        g.step(t(k), &r);
    }
    assert!(g.counters().watchdog_trips >= 1);
    g.offer(t(k), &cmd(0, [0.005, 0.0, 0.0], 10.0)).expect("a restarted planner's first command after the watchdog");
    assert_eq!(g.step(t(k), &r).applied_seq, Some(0));

    // So does an emergency-stop reset, after which no watchdog runs until a command comes.
    g.offer(t(k + 1), &cmd(40, [0.005, 0.0, 0.0], 10.0)).unwrap();
    g.engage_estop();
    g.reset_estop();
    g.offer(t(k + 2), &cmd(0, [0.005, 0.0, 0.0], 10.0)).expect("a planner restarted during an e-stop");
}
