//! The robot edge node on Zenoh: two peer sessions on loopback
//! (`tcp/127.0.0.1:<free port>`, multicast scouting off), the node on one,
//! a planner and an operator on the other. Every await is bounded.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::time::{Duration, Instant};

use shapeservo_edge_robot::{
    DriverConfig, KinematicDriver, NodeConfig, NodeExit, RobotError, SafetyConfig, WorkspaceBox,
    run_node,
};
use shapeservo_protocol::{
    CellId, EmergencyStop, Header, MessageKind, NodeId, RobotId, RobotMode, RobotState,
    SafetyEvent, VelocityCommand, decode, encode, keys, now_ns,
};
use shapeservo_tests::{free_port, open_listening_peer, open_peer, within};
use tokio::sync::{mpsc, oneshot};
use tokio::task::JoinHandle;
use zenoh::qos::{CongestionControl, Priority};

/// The bound for any single await.
const STEP: Duration = shapeservo_tests::STEP_TIMEOUT;

const ROBOT: &str = "ur5";
const NODE: &str = "edge-robot-test";

/// A node ticking at `rate_hz` with a `watchdog_s` watchdog, 0.01 m/s
/// saturation, and an acceleration limit that reaches full speed in one tick.
fn config(rate_hz: f64, watchdog_s: f64) -> NodeConfig {
    NodeConfig {
        robot: RobotId::new(ROBOT).unwrap(),
        node_id: NodeId::new(NODE).unwrap(),
        rate_hz,
        allowed_planner: None,
        allowed_operator: None,
        safety: SafetyConfig {
            max_speed_mps: [0.01; 3],
            max_accel_mps2: 0.01 * rate_hz,
            workspace: WorkspaceBox { min_m: [-0.5; 3], max_m: [0.5; 3] },
            watchdog_period_s: watchdog_s,
            tick_period_s: 1.0 / rate_hz,
            latency_budget_s: 0.0,
            allowed_sender: None,
        },
        driver: DriverConfig::Kinematic { initial_position_m: [0.0; 3] },
    }
}

type NodeTask = JoinHandle<Result<NodeExit<KinematicDriver>, RobotError>>;

/// The node on one session; a planner (and operator) on the other; an
/// observer of the robot state on the node's own session, so that it keeps
/// seeing the node when the planner's session goes away.
struct Rig {
    cell: CellId,
    planner: zenoh::Session,
    node_session: zenoh::Session,
    states: mpsc::UnboundedReceiver<RobotState>,
    _state_sub: zenoh::pubsub::Subscriber<()>,
    stop: Option<oneshot::Sender<()>>,
    node: Option<NodeTask>,
}

impl Rig {
    async fn start(config: NodeConfig) -> Rig {
        let cell = CellId::new(format!("test{}", free_port())).unwrap();
        let (node_session, port) = open_listening_peer("test", &[]).await;
        let planner = open_peer("test", None, &[port]).await;

        let (tx, states) = mpsc::unbounded_channel();
        let state_key = keys::robot_state(&cell, &config.robot).unwrap();
        let state_sub = within(
            "declare state subscriber",
            node_session.declare_subscriber(&state_key).callback(move |sample| {
                let state: RobotState = decode(&sample.payload().to_bytes()).unwrap();
                let _ = tx.send(state);
            }),
        )
        .await
        .unwrap();

        let (stop, stopped) = oneshot::channel::<()>();
        let node = {
            let session = node_session.clone();
            let cell = cell.clone();
            tokio::spawn(async move {
                run_node(&session, &cell, &config, KinematicDriver::new(nalgebra::Vector3::zeros())?, async {
                    let _ = stopped.await;
                })
                .await
            })
        };
        let rig = Rig {
            cell,
            planner,
            node_session,
            states,
            _state_sub: state_sub,
            stop: Some(stop),
            node: Some(node),
        };
        rig.wait_until_planner_sees_the_node().await;
        rig
    }

    /// The node declares its subscribers before its liveliness token, and
    /// declarations travel in order on the one link: once the planner sees
    /// the token, a command it sends reaches the node.
    async fn wait_until_planner_sees_the_node(&self) {
        let key = keys::alive(&self.cell, keys::Role::Robot, &NodeId::new(NODE).unwrap()).unwrap();
        let tokens = within("liveliness subscriber", self.planner.liveliness().declare_subscriber(&key).history(true)).await.unwrap();
        let sample = within("the node's liveliness token reaches the planner", tokens.recv_async()).await.unwrap();
        assert_eq!(sample.key_expr().as_str(), key.as_str());
    }

    fn command_bytes(seq: u64, v: &[f64], valid_for_s: f64, sender: &str) -> Vec<u8> {
        Self::command_bytes_at(now_ns(), seq, v, valid_for_s, sender)
    }

    /// A command stamped `now` on the sender's clock.
    fn command_bytes_at(now: u64, seq: u64, v: &[f64], valid_for_s: f64, sender: &str) -> Vec<u8> {
        let valid_until_ns = if valid_for_s >= 0.0 {
            now + (valid_for_s * 1e9) as u64
        } else {
            now - (-valid_for_s * 1e9) as u64
        };
        let msg = VelocityCommand {
            header: Header::at(MessageKind::VelocityCommand, seq, NodeId::new(sender).unwrap(), now),
            velocity_mps: v.to_vec(),
            valid_until_ns,
            observation_seq: seq,
        };
        // Plain postcard, not `encode`: `encode` refuses the NaN and
        // wrong-dimension commands the tests need to send.
        postcard::to_stdvec(&msg).unwrap()
    }

    async fn put_command_bytes(session: &zenoh::Session, cell: &CellId, bytes: Vec<u8>) -> zenoh::Result<()> {
        session
            .put(keys::command(cell).unwrap(), bytes)
            .congestion_control(CongestionControl::Drop)
            .priority(Priority::RealTime)
            .express(true)
            .await
    }

    async fn send(&self, seq: u64, v: &[f64], valid_for_s: f64, sender: &str) {
        let bytes = Self::command_bytes(seq, v, valid_for_s, sender);
        within("put command", Self::put_command_bytes(&self.planner, &self.cell, bytes)).await.unwrap();
    }

    /// As `send`, but blocking instead of dropping when the link is congested, for
    /// tests that count every command.
    async fn send_reliably(&self, seq: u64, v: &[f64], valid_for_s: f64, sender: &str) {
        let bytes = Self::command_bytes(seq, v, valid_for_s, sender);
        let put = self.planner.put(keys::command(&self.cell).unwrap(), bytes).congestion_control(CongestionControl::Block);
        within("put command", put).await.unwrap();
    }

    async fn send_raw(&self, bytes: Vec<u8>) {
        let put = self.planner.put(keys::command(&self.cell).unwrap(), bytes).congestion_control(CongestionControl::Block);
        within("put raw payload", put).await.unwrap();
    }

    /// Sends `v` every `period_s`, valid for `valid_for_s`, from `sender`,
    /// until aborted. Errors (a closed session) are ignored: the point of
    /// some tests is to cut the link under it.
    fn stream(&self, v: [f64; 3], period_s: f64, valid_for_s: f64, sender: &'static str) -> JoinHandle<()> {
        let (session, cell) = (self.planner.clone(), self.cell.clone());
        tokio::spawn(async move {
            let mut interval = tokio::time::interval(Duration::from_secs_f64(period_s));
            for seq in 1.. {
                interval.tick().await;
                let bytes = Self::command_bytes(seq, &v, valid_for_s, sender);
                let _ = tokio::time::timeout(STEP, Self::put_command_bytes(&session, &cell, bytes)).await;
            }
        })
    }

    async fn estop(&self, engage: bool, sender: &str) {
        let msg = EmergencyStop {
            header: Header::new(MessageKind::EmergencyStop, 0, NodeId::new(sender).unwrap()),
            engage,
            reason: "test".into(),
        };
        let key = keys::estop(&self.cell, &RobotId::new(ROBOT).unwrap()).unwrap();
        within(
            "put e-stop",
            self.planner
                .put(key, encode(&msg).unwrap())
                .congestion_control(CongestionControl::Block)
                .priority(Priority::RealTime)
                .express(true),
        )
        .await
        .unwrap();
    }

    async fn next_state(&mut self) -> RobotState {
        within("next robot state", self.states.recv()).await.expect("state channel closed")
    }

    /// The first state that satisfies `pred`, and every state before it.
    async fn wait_for(&mut self, what: &str, pred: impl Fn(&RobotState) -> bool) -> (RobotState, Vec<RobotState>) {
        let mut before = Vec::new();
        within(what, async {
            loop {
                let s = self.states.recv().await.expect("state channel closed");
                if pred(&s) {
                    return (s, before);
                }
                before.push(s);
            }
        })
        .await
    }

    /// Every state published during the next `d`.
    async fn collect_for(&mut self, d: Duration) -> Vec<RobotState> {
        let end = Instant::now() + d;
        let mut out = Vec::new();
        while let Ok(Some(s)) = tokio::time::timeout_at(end.into(), self.states.recv()).await {
            out.push(s);
        }
        out
    }

    /// Drops what is queued, so that the next state is a fresh one.
    fn drain(&mut self) {
        while self.states.try_recv().is_ok() {}
    }

    async fn finish(mut self) -> NodeExit<KinematicDriver> {
        if let Some(stop) = self.stop.take() {
            let _ = stop.send(());
        }
        let node = self.node.take().unwrap();
        let exit = within("node shuts down", node).await.unwrap().unwrap();
        let _ = within("close planner", self.planner.close()).await;
        let _ = within("close node session", self.node_session.close()).await;
        exit
    }
}

impl Drop for Rig {
    fn drop(&mut self) {
        if let Some(node) = &self.node {
            node.abort();
        }
    }
}

fn speed(s: &RobotState) -> f64 {
    s.applied_velocity_mps.iter().map(|v| v * v).sum::<f64>().sqrt()
}

fn moving(s: &RobotState) -> bool {
    speed(s) > 0.0
}

fn seconds_between(earlier_ns: u64, later_ns: u64) -> f64 {
    (later_ns as f64 - earlier_ns as f64) * 1e-9
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn commands_move_the_robot_and_state_is_published_at_the_rate() {
    let rate_hz = 50.0;
    let mut rig = Rig::start(config(rate_hz, 0.2)).await;
    let planner = rig.stream([0.01, 0.0, 0.0], 0.02, 0.3, "planner");
    let (first, _) = rig.wait_for("robot running", |s| s.mode == RobotMode::Running && moving(s)).await;
    assert_eq!(first.robot.as_str(), ROBOT);
    assert_eq!(first.header.sender.as_str(), NODE);

    let window = rig.collect_for(Duration::from_secs(1)).await;
    planner.abort();
    assert!(window.len() >= 2);
    for pair in window.windows(2) {
        assert!(pair[1].header.seq > pair[0].header.seq, "seq must increase: {} then {}", pair[0].header.seq, pair[1].header.seq);
    }
    let (a, b) = (&window[0], &window[window.len() - 1]);
    let elapsed_s = seconds_between(a.header.stamp_ns, b.header.stamp_ns);
    let ticks = (b.header.seq - a.header.seq) as f64;
    let measured_hz = ticks / elapsed_s;
    assert!((measured_hz - rate_hz).abs() < 0.2 * rate_hz, "tick rate {measured_hz:.1} Hz, configured {rate_hz} Hz");
    // Missed ticks are skipped, and nearly every tick is published.
    assert!(window.len() as f64 >= 0.6 * rate_hz, "{} states in 1 s at {rate_hz} Hz", window.len());

    let dx = b.position_m[0] - a.position_m[0];
    let max_dx = 0.01 * (ticks / rate_hz) + 1e-12;
    assert!(dx > 0.5 * max_dx, "moved only {dx} m in {ticks} ticks");
    assert!(dx <= max_dx, "moved {dx} m, over the 0.01 m/s limit ({max_dx} m)");
    assert!(window.iter().all(|s| s.applied_velocity_mps[0] <= 0.01 && s.position_m[1] == 0.0));
    assert!(window.iter().filter(|s| s.mode == RobotMode::Running).count() as f64 > 0.8 * window.len() as f64);
    assert!(window.iter().all(|s| s.safety.rejected == 0 && s.safety.unauthorised == 0));

    let last_seen = window[window.len() - 1].position_m;
    let exit = rig.finish().await;
    assert!(exit.ticks as f64 >= ticks);
    assert!(exit.counters.accepted > 20);
    assert!(exit.driver.position_m()[0] >= last_seen[0]);
    assert_eq!(exit.driver.velocity_mps(), nalgebra::Vector3::zeros(), "the driver is stopped on shutdown");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn watchdog_stops_motion_after_commands_stop_and_after_the_link_is_cut() {
    let (rate_hz, watchdog_s) = (100.0, 0.1);
    let tick_s = 1.0 / rate_hz;
    // Scheduling slack on a loaded 2-core machine.
    let slack_s = 0.05;
    let mut rig = Rig::start(config(rate_hz, watchdog_s)).await;

    // Commands valid for a whole second: only the watchdog can stop them.
    let planner = rig.stream([0.0, 0.01, 0.0], 0.01, 1.0, "planner");
    rig.wait_for("robot running", moving).await;
    planner.abort();
    let _ = planner.await;
    let stopped_sending_ns = now_ns();
    let (still, _) = rig.wait_for("motion stops", |s| s.header.stamp_ns > stopped_sending_ns && !moving(s)).await;
    let delay_s = seconds_between(stopped_sending_ns, still.header.stamp_ns);
    assert!(delay_s <= watchdog_s + tick_s + slack_s, "stopped {delay_s:.3} s after the last command");
    let (tripped, _) = rig.wait_for("watchdog trip reported", |s| s.safety.watchdog >= 1).await;
    assert_eq!(tripped.mode, RobotMode::Idle);
    // Still stopped a while later.
    let later = rig.collect_for(Duration::from_millis(200)).await;
    assert!(later.iter().all(|s| !moving(s) && s.position_m == later[0].position_m));

    // Again, and this time close the planner's session while it streams.
    let planner = rig.stream([0.0, 0.01, 0.0], 0.01, 1.0, "planner");
    rig.wait_for("robot running again", moving).await;
    within("close planner session", rig.planner.close()).await.unwrap();
    let cut_ns = now_ns();
    let (still, _) = rig.wait_for("motion stops after the link is cut", |s| s.header.stamp_ns > cut_ns && !moving(s)).await;
    let delay_s = seconds_between(cut_ns, still.header.stamp_ns);
    assert!(delay_s <= watchdog_s + tick_s + slack_s, "stopped {delay_s:.3} s after the link was cut");
    rig.wait_for("second watchdog trip", |s| s.safety.watchdog >= 2).await;
    let later = rig.collect_for(Duration::from_millis(200)).await;
    assert!(later.iter().all(|s| !moving(s)));
    planner.abort();

    let exit = rig.finish().await;
    assert_eq!(exit.counters.watchdog_trips, 2);
}

/// A planner whose clock is 10 s ahead of or behind the robot's: its commands last the
/// validity it gave them, timed from their arrival. Judged by the wall clocks, the first
/// would have been valid for ten seconds and the second expired on arrival.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_planner_clock_ten_seconds_off_changes_neither_whether_nor_how_long_a_command_moves_the_arm() {
    let rate_hz = 100.0;
    let valid_s = 0.1;
    for skew_ns in [10_000_000_000i64, -10_000_000_000] {
        // A long watchdog, so that only expiry can stop motion here.
        let mut rig = Rig::start(config(rate_hz, 2.0)).await;
        let planner_now = (i128::from(now_ns()) + i128::from(skew_ns)) as u64;
        let bytes = Rig::command_bytes_at(planner_now, 1, &[0.01, 0.0, 0.0], valid_s, "planner");
        let put = rig.planner.put(keys::command(&rig.cell).unwrap(), bytes).congestion_control(CongestionControl::Block);
        within("put command", put).await.unwrap();
        let (running, _) = rig.wait_for("the command moves the arm", |s| moving(s) && s.last_command_seq == Some(1)).await;
        let (stopped, _) = rig.wait_for("the command expires", |s| s.safety.expired >= 1 && !moving(s)).await;
        // Stopped by its own deadline, within its 0.1 s of validity and a few ticks.
        let moved_for = seconds_between(running.header.stamp_ns, stopped.header.stamp_ns);
        assert!(moved_for < valid_s + 0.05, "skew {skew_ns} ns: still moving {moved_for} s after the first state in motion");
        assert_eq!(stopped.safety.watchdog, 0, "expiry, not the watchdog, stopped it");
        let exit = rig.finish().await;
        assert_eq!(exit.counters.expired, 1);
    }
}

/// A recording's commands played back into a cell with no planner: stamped two minutes
/// ago, they are refused as expired and the arm never moves, though the first of them
/// arrives "on time" for the arrival-timed deadline.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn commands_replayed_from_minutes_ago_never_move_the_arm() {
    let mut rig = Rig::start(config(100.0, 2.0)).await;
    let recorded_at = now_ns() - 120_000_000_000;
    for seq in 1..=5u64 {
        let bytes = Rig::command_bytes_at(recorded_at + seq * 10_000_000, seq, &[0.01, 0.0, 0.0], 0.3, "planner");
        let put = rig.planner.put(keys::command(&rig.cell).unwrap(), bytes).congestion_control(CongestionControl::Block);
        within("put command", put).await.unwrap();
    }
    let (counted, before) = rig.wait_for("five refused commands", |s| s.safety.expired >= 5).await;
    assert!(before.iter().chain([&counted]).all(|s| !moving(s) && s.position_m == [0.0; 3]), "the arm moved");
    rig.finish().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn expired_commands_are_not_applied() {
    let rate_hz = 100.0;
    // A long watchdog, so that only expiry can stop motion here.
    let mut rig = Rig::start(config(rate_hz, 1.0)).await;

    for seq in 1..=10 {
        rig.send_reliably(seq, &[0.01, 0.0, 0.0], -0.001, "planner").await;
    }
    let (counted, before) = rig.wait_for("ten expired commands counted", |s| s.safety.expired >= 10).await;
    assert_eq!(counted.safety.expired, 10);
    assert!(before.iter().chain([&counted]).all(|s| !moving(s) && s.position_m == [0.0; 3] && s.mode == RobotMode::Idle));

    // A command valid for 60 ms: applied, then stopped by its deadline.
    let valid_s = 0.06;
    let sent_ns = now_ns();
    rig.send(11, &[0.01, 0.0, 0.0], valid_s, "planner").await;
    let (running, _) = rig.wait_for("the fresh command is applied", moving).await;
    assert_eq!(running.last_command_seq, Some(11));
    let window = rig.collect_for(Duration::from_millis(300)).await;
    let deadline_ns = sent_ns + (valid_s * 1e9) as u64;
    let after: Vec<_> = window
        .iter()
        .filter(|s| seconds_between(deadline_ns, s.header.stamp_ns) > 1.0 / rate_hz + 0.03)
        .collect();
    assert!(after.len() > 10);
    assert!(after.iter().all(|s| !moving(s) && s.last_command_seq.is_none()), "motion past valid_until");
    let last = window.last().unwrap();
    assert_eq!(last.safety.expired, 11);
    assert_eq!(last.safety.watchdog, 0, "expiry, not the watchdog, stopped it");
    assert!(last.position_m[0] > 0.0 && last.position_m[0] <= 0.01 * (valid_s + 1.0 / rate_hz));

    let exit = rig.finish().await;
    assert_eq!(exit.counters.expired, 11);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn bad_payloads_are_rejected_counted_and_the_node_keeps_running() {
    let mut rig = Rig::start(config(100.0, 0.2)).await;

    rig.send_reliably(1, &[f64::NAN, 0.0, 0.0], 0.5, "planner").await;
    rig.send_reliably(2, &[0.0, f64::INFINITY, 0.0], 0.5, "planner").await;
    rig.send_reliably(3, &[0.01, 0.0], 0.5, "planner").await;
    rig.send_reliably(4, &[0.01, 0.0, 0.0, 0.0], 0.5, "planner").await;
    rig.send_raw(b"\xff\xfe garbage \x00".to_vec()).await;
    rig.send_raw(Vec::new()).await;
    // Another message kind on the command key.
    let stop = EmergencyStop {
        header: Header::new(MessageKind::EmergencyStop, 0, NodeId::new("planner").unwrap()),
        engage: false,
        reason: String::new(),
    };
    rig.send_raw(encode(&stop).unwrap()).await;
    // A valid command with bytes after it.
    let mut trailing = Rig::command_bytes(5, &[0.01, 0.0, 0.0], 0.5, "planner");
    trailing.push(0);
    rig.send_raw(trailing).await;

    let (counted, before) = rig.wait_for("eight rejections counted", |s| s.safety.rejected >= 8).await;
    assert_eq!(counted.safety.rejected, 8);
    let all: Vec<_> = before.iter().chain([&counted]).collect();
    assert!(all.iter().any(|s| s.events.contains(&SafetyEvent::Rejected)));
    assert!(all.iter().all(|s| !moving(s) && s.position_m == [0.0; 3]), "a bad payload moved the robot");
    for pair in all.windows(2) {
        assert!(pair[1].header.seq > pair[0].header.seq);
    }

    // The node is alive and obeys the next good command.
    let seq_before = rig.next_state().await.header.seq;
    let planner = rig.stream([0.0, 0.0, 0.01], 0.01, 0.3, "planner");
    let (running, _) = rig.wait_for("a good command after the bad ones", moving).await;
    planner.abort();
    assert!(running.header.seq > seq_before);
    assert_eq!(running.safety.rejected, 8);

    let exit = rig.finish().await;
    assert_eq!(exit.counters.rejected_non_finite, 2);
    assert_eq!(exit.counters.rejected_wrong_dimension, 2);
    assert_eq!(exit.counters.rejected_undecodable, 4);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn estop_via_the_key_stops_motion_and_latches_until_the_operator_releases_it() {
    let mut cfg = config(100.0, 0.2);
    cfg.allowed_operator = Some(NodeId::new("operator").unwrap());
    let mut rig = Rig::start(cfg).await;

    let planner = rig.stream([0.01, 0.01, 0.0], 0.01, 0.3, "planner");
    rig.wait_for("robot running", moving).await;
    // Any sender may stop the robot.
    rig.estop(true, "someone").await;
    let (stopped, _) = rig.wait_for("e-stop engaged", |s| s.mode == RobotMode::EmergencyStopped).await;
    assert!(!moving(&stopped));
    assert_eq!(stopped.safety.estops, 1);

    // The planner keeps streaming; the latch holds.
    let held = rig.collect_for(Duration::from_millis(250)).await;
    assert!(held.len() > 10);
    assert!(held.iter().all(|s| s.mode == RobotMode::EmergencyStopped && !moving(s) && s.position_m == stopped.position_m));

    // A release from anyone but the operator is ignored.
    rig.estop(false, "intruder").await;
    let held = rig.collect_for(Duration::from_millis(200)).await;
    assert!(held.iter().all(|s| s.mode == RobotMode::EmergencyStopped && !moving(s)));

    rig.estop(false, "operator").await;
    let (resumed, _) = rig.wait_for("motion resumes after the release", moving).await;
    assert_eq!(resumed.mode, RobotMode::Running);
    let later = rig.collect_for(Duration::from_millis(100)).await;
    planner.abort();
    assert!(later.last().unwrap().position_m[0] > stopped.position_m[0]);

    let exit = rig.finish().await;
    assert_eq!(exit.counters.estop_engaged, 1);
    assert!(exit.counters.ignored_during_estop > 10);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn commands_from_a_non_allowed_sender_are_ignored_and_counted() {
    let mut cfg = config(100.0, 0.2);
    cfg.allowed_planner = Some(NodeId::new("planner").unwrap());
    let mut rig = Rig::start(cfg).await;

    for seq in 1..=20 {
        rig.send_reliably(seq, &[0.01, 0.0, 0.0], 0.5, "intruder").await;
    }
    let (counted, before) = rig.wait_for("twenty unauthorised commands counted", |s| s.safety.unauthorised >= 20).await;
    assert_eq!(counted.safety.unauthorised, 20);
    let all: Vec<_> = before.iter().chain([&counted]).collect();
    assert!(all.iter().any(|s| s.events.contains(&SafetyEvent::Unauthorised)));
    assert!(all.iter().all(|s| !moving(s) && s.position_m == [0.0; 3] && s.mode == RobotMode::Idle));
    let quiet = rig.collect_for(Duration::from_millis(100)).await;
    assert!(quiet.iter().all(|s| !moving(s)));

    // The allowed planner is obeyed, even with the intruder still talking.
    let intruder = rig.stream([-0.01, 0.0, 0.0], 0.01, 0.3, "intruder");
    let planner = rig.stream([0.01, 0.0, 0.0], 0.01, 0.3, "planner");
    rig.wait_for("the planner's command is applied", moving).await;
    rig.drain();
    let window = rig.collect_for(Duration::from_millis(200)).await;
    planner.abort();
    intruder.abort();
    assert!(window.iter().all(|s| s.applied_velocity_mps[0] >= 0.0), "the intruder's velocity was applied");
    assert!(window.last().unwrap().position_m[0] > 0.0);

    let exit = rig.finish().await;
    assert!(exit.counters.unauthorised > 20);
}
