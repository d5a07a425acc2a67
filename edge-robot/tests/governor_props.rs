//! Property tests: for any limits and any command stream, including NaN,
//! Inf, wrong dimensions, absurd magnitudes, stale deadlines, silences and
//! emergency stops, the TCP stays in the workspace and every tick's motion
//! respects saturation and acceleration limits; and behind a driver that is late
//! by up to the latency budget, with jittered and missed ticks, the TCP stays in
//! the workspace at every instant.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

mod common;

use nalgebra::Vector3;
use proptest::prelude::*;
use shapeservo_edge_robot::{
    KinematicDriver, RobotEdge, SafetyConfig, SafetyGovernor, VelocityCommand, WorkspaceBox,
};

#[derive(Debug, Clone)]
enum Step {
    Silence,
    Command { velocity: Vec<f64>, valid_for_s: f64 },
    EStop,
    Reset,
}

fn component() -> impl Strategy<Value = f64> {
    prop_oneof![
        8 => -0.05f64..0.05,
        2 => -1e9f64..1e9,
        1 => Just(f64::NAN),
        1 => Just(f64::INFINITY),
        1 => Just(f64::NEG_INFINITY),
        1 => Just(0.0),
    ]
}

fn step() -> impl Strategy<Value = Step> {
    prop_oneof![
        3 => Just(Step::Silence),
        12 => (prop::collection::vec(component(), 3), -0.5f64..3.0)
            .prop_map(|(velocity, valid_for_s)| Step::Command { velocity, valid_for_s }),
        1 => (prop::collection::vec(component(), 0..6), 0.0f64..3.0)
            .prop_map(|(velocity, valid_for_s)| Step::Command { velocity, valid_for_s }),
        1 => Just(Step::EStop),
        1 => Just(Step::Reset),
    ]
}

fn limits() -> impl Strategy<Value = (SafetyConfig, [f64; 3])> {
    (
        prop::array::uniform3(0.001f64..0.2),
        0.005f64..3.0,
        0.002f64..0.2,
        1.0f64..15.0,
        prop::array::uniform3(-1.0f64..1.0),
        prop::array::uniform3(0.002f64..0.5),
        prop::array::uniform3(0.0f64..1.0),
    )
        .prop_map(|(v_max, a_max, dt, wd_ticks, centre, half, start)| {
            let min_m = [0, 1, 2].map(|i| centre[i] - half[i]);
            let max_m = [0, 1, 2].map(|i| centre[i] + half[i]);
            let r0 = [0, 1, 2].map(|i| min_m[i] + start[i] * (max_m[i] - min_m[i]));
            let config = SafetyConfig {
                max_speed_mps: v_max,
                max_accel_mps2: a_max,
                workspace: WorkspaceBox { min_m, max_m },
                watchdog_period_s: dt * wd_ticks,
                tick_period_s: dt,
                latency_budget_s: 0.0,
                allowed_sender: None,
            };
            (config, r0)
        })
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 512, ..ProptestConfig::default() })]

    #[test]
    fn limits_hold_for_any_command_stream(
        (config, r0) in limits(),
        steps in prop::collection::vec(step(), 1..250),
    ) {
        let dt = config.tick_period_s;
        let delta = config.max_delta_v_mps();
        let wd = config.watchdog_period_s;
        let v_max = config.max_speed_mps;
        let workspace = config.workspace;
        let mut node = RobotEdge::new(KinematicDriver::new(Vector3::from(r0)).unwrap(), config).unwrap();
        let mut prev_u: Vector3<f64> = Vector3::zeros();
        let mut prev_r = Vector3::from(r0);
        // Mirror of the governor's view of the accepted command: receipt time
        // and valid_until.
        let mut active: Option<(f64, f64)> = None;

        for (k, step) in steps.iter().enumerate() {
            let now = k as f64 * dt;
            let mut estop_tick = false;
            let command = match step {
                Step::Silence => None,
                Step::Command { velocity, valid_for_s } => Some(VelocityCommand {
                    seq: k as u64,
                    sender: "planner".into(),
                    velocity_mps: velocity.clone(),
                    valid_until_s: now + valid_for_s,
                }),
                Step::EStop => {
                    node.engage_estop().unwrap();
                    active = None;
                    estop_tick = true;
                    None
                }
                Step::Reset => {
                    if node.governor().estop_engaged() {
                        active = None;
                    }
                    node.reset_estop();
                    None
                }
            };
            let accepted_before = node.governor().counters().accepted;
            let status = node.tick(now, command.as_ref());
            if node.governor().counters().accepted > accepted_before
                && let Some(c) = &command
            {
                active = Some((now, c.valid_until_s));
            }
            let u = status.velocity_mps;
            let r = node.driver().position_m();

            prop_assert!(workspace.contains(&r, 1e-9), "left the box at tick {k}: {r:?}");
            for i in 0..3 {
                prop_assert!(u[i].abs() <= v_max[i] * (1.0 + 1e-12), "saturation broken at tick {k}");
                prop_assert!((r[i] - prev_r[i]).abs() <= v_max[i] * dt * (1.0 + 1e-9) + 1e-15);
                if !(estop_tick || status.estop_engaged) {
                    prop_assert!(
                        (u[i] - prev_u[i]).abs() <= delta * (1.0 + 1e-9) + 1e-15,
                        "acceleration broken at tick {k}: {} -> {}", prev_u[i], u[i]
                    );
                }
            }
            if status.estop_engaged {
                prop_assert_eq!(u, Vector3::zeros());
            }
            match active {
                // Never commanded (or e-stop reset since): no motion.
                None => prop_assert_eq!(u, Vector3::zeros()),
                // Watchdog: zero one period after the last accepted command.
                Some((receipt, _)) if now >= receipt + wd => {
                    prop_assert_eq!(u, Vector3::zeros(), "watchdog missed at tick {}", k)
                }
                // Expired: the command's velocity is not applied; only braking
                // at the acceleration limit towards zero remains.
                Some((_, valid_until)) if now >= valid_until => {
                    for i in 0..3 {
                        let braked = (prev_u[i].abs() - delta).max(0.0);
                        prop_assert!(
                            u[i].abs() <= braked * (1.0 + 1e-9) + 1e-15 && u[i] * prev_u[i] >= 0.0,
                            "expired command applied at tick {k}: {} -> {}", prev_u[i], u[i]
                        );
                    }
                }
                Some(_) => {}
            }
            prev_u = u;
            prev_r = r;
        }
        prop_assert_eq!(node.governor().counters().limit_conflicts, 0);
    }
}

/// An arm behind a late driver, like the URScript on a real controller across a network:
/// the velocity of each tick reaches it, in order, up to the latency budget after the
/// tick; it acts until the next one arrives, and for at most one tick period and the
/// budget (the script's heartbeat timeout, after which it stops the arm).
struct LateArm {
    r0: Vector3<f64>,
    heartbeat_s: f64,
    /// (arrival, velocity), in order of arrival.
    arrivals: Vec<(f64, Vector3<f64>)>,
}

impl LateArm {
    fn send(&mut self, tick_s: f64, lag_s: f64, velocity: Vector3<f64>) {
        let arrival = self.arrivals.last().map_or(tick_s + lag_s, |(a, _)| a.max(tick_s + lag_s));
        self.arrivals.push((arrival, velocity));
    }

    /// When velocity `j` stops acting, as far as the arrivals so far tell.
    fn end_of(&self, j: usize) -> f64 {
        let (start, _) = self.arrivals[j];
        let next = self.arrivals.get(j + 1).map_or(f64::INFINITY, |(a, _)| *a);
        next.min(start + self.heartbeat_s)
    }

    fn position_at(&self, t: f64) -> Vector3<f64> {
        let mut r = self.r0;
        for (j, (start, v)) in self.arrivals.iter().enumerate() {
            let acted = (self.end_of(j).min(t) - start).max(0.0);
            r += v * acted;
        }
        r
    }

    /// Every instant at which the motion changes: where the TCP is farthest out.
    fn breakpoints(&self) -> Vec<f64> {
        (0..self.arrivals.len()).flat_map(|j| [self.arrivals[j].0, self.end_of(j)]).collect()
    }
}

/// One tick's timing: how much later than one period after the previous it comes (as a
/// fraction of the period, negative for early), how many ticks before it were missed,
/// and how late its velocity reaches the arm (as a fraction of the budget).
fn timing() -> impl Strategy<Value = (f64, u32, f64)> {
    (
        -0.3f64..0.5,
        prop_oneof![8 => Just(0u32), 2 => 1u32..3, 1 => 3u32..8],
        prop_oneof![1 => Just(0.0), 1 => Just(1.0), 3 => 0.0f64..1.0],
    )
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 256, ..ProptestConfig::default() })]

    #[test]
    fn a_late_driver_keeps_the_tcp_in_the_box(
        (config, r0) in limits(),
        budget_ticks in prop_oneof![1 => Just(0.0), 4 => 0.0f64..5.0],
        steps in prop::collection::vec((step(), timing()), 1..200),
    ) {
        let dt = config.tick_period_s;
        let budget = budget_ticks * dt;
        let workspace = config.workspace;
        let config = SafetyConfig { latency_budget_s: budget, ..config };
        let mut governor = SafetyGovernor::new(config).unwrap();
        let mut arm = LateArm { r0: Vector3::from(r0), heartbeat_s: dt + budget, arrivals: Vec::new() };
        let mut now = 0.0;
        for (k, (step, (jitter, missed, lag))) in steps.iter().enumerate() {
            now += dt * (1.0 + jitter + f64::from(*missed));
            if let Step::Command { velocity, valid_for_s } = step {
                let command = VelocityCommand {
                    seq: k as u64,
                    sender: "planner".into(),
                    velocity_mps: velocity.clone(),
                    valid_until_s: now + valid_for_s,
                };
                let _ = governor.offer(now, &command);
            }
            let r = arm.position_at(now);
            prop_assert!(workspace.contains(&r, 1e-9), "left the box before tick {k}: {r:?}");
            let out = governor.step(now, &r);
            arm.send(now, lag * budget, out.velocity_mps);
        }
        for t in arm.breakpoints() {
            let r = arm.position_at(t);
            prop_assert!(workspace.contains(&r, 1e-9), "left the box at t = {t} s: {r:?}");
        }
    }
}
