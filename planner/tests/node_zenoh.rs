//! The planner node over Zenoh on loopback, against a linear plant that the
//! test simulates: s = s0 + J·(r − r0), with the planner's commands applied.
//! Two peer sessions per test on `tcp/127.0.0.1:<free port>`, multicast
//! scouting off; every await is bounded by a timeout.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use nalgebra::{Matrix6x3, Vector3, Vector6};
use shapeservo_planner::node::{EpochClock, NodeConfig, NodeSummary, RunLog, RunLogRecord, run_node};
use shapeservo_planner::{PlannerConfig, PlannerError};
use shapeservo_protocol::keys::{self, Role};
use shapeservo_protocol::{
    CameraId, CellId, FallbackState, FeatureSpecRef, FilledFrom, Header, MessageKind, ModelId,
    NodeId, Observation, PlannerState, PlannerStatus, RobotId, RobotMode, RobotState,
    SafetyCounters, Target, VelocityCommand, decode, encode, now_ns, samples,
};
use tokio::sync::oneshot;

const STEP_TIMEOUT: Duration = Duration::from_secs(10);
const PERIOD_S: f64 = 0.02;
const VALIDITY_S: f64 = 0.04;
const SPEC: FeatureSpecRef = FeatureSpecRef { hash: 0x5eed, dim: 6 };
const DONE_THRESHOLD: f64 = 1e-3;

async fn within<T>(what: &str, fut: impl std::future::IntoFuture<Output = T>) -> T {
    match tokio::time::timeout(STEP_TIMEOUT, fut).await {
        Ok(v) => v,
        Err(_) => panic!("timed out after {STEP_TIMEOUT:?}: {what}"),
    }
}

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .map(|a| a.port())
        .unwrap()
}

/// A loopback peer configuration, built here directly so that the test
/// depends only on Zenoh's own options.
fn peer_config(listen: &[String], connect: &[String]) -> zenoh::Config {
    let mut config = zenoh::Config::default();
    let list = |v: &[String]| serde_json::to_string(v).unwrap();
    config.insert_json5("mode", "\"peer\"").unwrap();
    config.insert_json5("scouting/multicast/enabled", "false").unwrap();
    config.insert_json5("listen/endpoints", &list(listen)).unwrap();
    config.insert_json5("connect/endpoints", &list(connect)).unwrap();
    config
}

/// Two linked peers. The listening port is picked free beforehand (Zenoh reports no
/// loopback listener to read back); if another process takes it first, the next one.
async fn linked_pair(_cell: &CellId) -> (zenoh::Session, zenoh::Session) {
    for _ in 0..8 {
        let ep = format!("tcp/127.0.0.1:{}", free_port());
        let Ok(a) = within("open listening peer", zenoh::open(peer_config(std::slice::from_ref(&ep), &[]))).await else { continue };
        let b = within("open connecting peer", zenoh::open(peer_config(&[], &[ep]))).await.unwrap();
        return (a, b);
    }
    panic!("no loopback port could be bound in 8 attempts")
}

fn plant_jacobian() -> Matrix6x3<f64> {
    Matrix6x3::new(
        1.0, 0.2, 0.0, //
        0.0, 1.0, 0.3, //
        0.1, 0.0, 1.0, //
        0.5, -0.4, 0.2, //
        -0.3, 0.6, 0.1, //
        0.2, 0.1, -0.7,
    )
}

fn r0() -> Vector3<f64> {
    Vector3::new(0.45, 0.0, 0.25)
}

fn s0() -> Vector6<f64> {
    Vector6::new(0.1, -0.2, 0.3, 0.05, 0.0, -0.1)
}

fn features_at(r: &Vector3<f64>) -> Vector6<f64> {
    s0() + plant_jacobian() * (r - r0())
}

/// The target: features after a displacement of (2, −1.5, 1) cm.
fn target_displacement() -> Vector3<f64> {
    Vector3::new(0.02, -0.015, 0.01)
}

fn node_config() -> NodeConfig {
    let mut planner = PlannerConfig::default();
    planner.control.period_s = PERIOD_S;
    planner.control.max_observation_age_s = 0.2;
    planner.control.max_blind_s = 0.4;
    planner.control.done_threshold = DONE_THRESHOLD;
    planner.control.command_validity_s = VALIDITY_S;
    planner.mpc.velocity_min_mps = [-0.05; 3];
    planner.mpc.velocity_max_mps = [0.05; 3];
    planner.mpc.workspace = Some(shapeservo_planner::config::WorkspaceBounds {
        min_m: [0.2, -0.3, 0.05],
        max_m: [0.7, 0.3, 0.5],
    });
    // Ĵ_0 is 25 % off the plant's, with a rotation of the columns' weights.
    let j = plant_jacobian();
    let j0: Vec<[f64; 3]> = (0..6)
        .map(|i| [1.25 * j[(i, 0)], 0.8 * j[(i, 1)] + 0.05, 1.1 * j[(i, 2)]])
        .collect();
    NodeConfig {
        planner,
        feature_spec: Some(SPEC),
        initial_jacobian: Some(j0),
        max_robot_state_age_s: 0.2,
        run_log_flush_every: 1,
    }
}

fn node(name: &str) -> NodeId {
    NodeId::new(name).unwrap()
}

fn target_message(seq: u64) -> Target {
    let s_star = features_at(&(r0() + target_displacement()));
    Target {
        frame: shapeservo_protocol::Frame::Camera,
        header: Header::new(MessageKind::Target, seq, node("operator")),
        feature_spec: SPEC,
        features: s_star.as_slice().to_vec(),
        points: Vec::new(),
        tolerance: None,
    }
}

fn observation_message(seq: u64, r: &Vector3<f64>, filled_from: FilledFrom) -> Observation {
    let s = features_at(r);
    let now = now_ns();
    Observation {
        frame: shapeservo_protocol::Frame::Camera,
        header: Header::at(MessageKind::Observation, seq, node("camera"), now),
        camera: CameraId::new("d455").unwrap(),
        capture_stamp_ns: now,
        usable: true,
        points: vec![[0.0, 0.0, 0.8], [0.1, 0.0, 0.8]],
        visible: vec![true, true],
        filled_from,
        feature_spec: SPEC,
        features: s.as_slice().to_vec(),
    }
}

fn robot_message(seq: u64, r: &Vector3<f64>, applied: &Vector3<f64>) -> RobotState {
    RobotState {
        header: Header::new(MessageKind::RobotState, seq, node("robot")),
        robot: RobotId::new("ur5").unwrap(),
        mode: RobotMode::Running,
        position_m: [r[0], r[1], r[2]],
        applied_velocity_mps: [applied[0], applied[1], applied[2]],
        last_command_seq: None,
        safety: SafetyCounters::default(),
        events: Vec::new(),
    }
}

/// What the simulated plant is told to do.
#[derive(Debug, Default)]
struct PlantControl {
    stop_observations: AtomicBool,
    fill_from_prediction: AtomicBool,
    /// Raw payloads to publish on the observation key instead of the next
    /// good observations, one per plant tick.
    inject: Mutex<Vec<Vec<u8>>>,
}

struct Harness {
    cell: CellId,
    planner_session: zenoh::Session,
    test_session: zenoh::Session,
    commands: Arc<Mutex<Vec<VelocityCommand>>>,
    statuses: Arc<Mutex<Vec<PlannerStatus>>>,
    /// Woken whenever a command or a status arrives.
    arrived: Arc<tokio::sync::Notify>,
    position: Arc<Mutex<Vector3<f64>>>,
    control: Arc<PlantControl>,
    stop_plant: Option<oneshot::Sender<()>>,
    plant: Option<tokio::task::JoinHandle<()>>,
    stop_node: Option<oneshot::Sender<()>>,
    node: Option<tokio::task::JoinHandle<Result<NodeSummary, PlannerError>>>,
    _subscribers: Vec<zenoh::pubsub::Subscriber<()>>,
}

impl Harness {
    async fn start(cell: &str, run_log: Option<RunLog>, control: PlantControl) -> Self {
        let cell = CellId::new(cell).unwrap();
        let (planner_session, test_session) = linked_pair(&cell).await;

        let commands = Arc::new(Mutex::new(Vec::<VelocityCommand>::new()));
        let statuses = Arc::new(Mutex::new(Vec::<PlannerStatus>::new()));
        let arrived = Arc::new(tokio::sync::Notify::new());
        let command_sub = {
            let (commands, arrived) = (commands.clone(), arrived.clone());
            within(
                "subscribe to commands",
                test_session
                    .declare_subscriber(keys::command(&cell).unwrap())
                    .callback(move |sample| {
                        let cmd: VelocityCommand = decode(&sample.payload().to_bytes()).unwrap();
                        commands.lock().unwrap().push(cmd);
                        arrived.notify_waiters();
                    }),
            )
            .await
            .unwrap()
        };
        let status_sub = {
            let (statuses, arrived) = (statuses.clone(), arrived.clone());
            within(
                "subscribe to status",
                test_session
                    .declare_subscriber(keys::planner_status(&cell).unwrap())
                    .callback(move |sample| {
                        let st: PlannerStatus = decode(&sample.payload().to_bytes()).unwrap();
                        statuses.lock().unwrap().push(st);
                        arrived.notify_waiters();
                    }),
            )
            .await
            .unwrap()
        };

        let (stop_node, stop_node_rx) = oneshot::channel::<()>();
        let node = {
            let session = planner_session.clone();
            let cell = cell.clone();
            tokio::spawn(async move {
                run_node(
                    &session,
                    &cell,
                    &node("planner-test"),
                    node_config(),
                    EpochClock::new(),
                    run_log,
                    async move {
                        let _ = stop_node_rx.await;
                    },
                )
                .await
            })
        };

        let position = Arc::new(Mutex::new(r0()));
        let control = Arc::new(control);
        let (stop_plant, mut stop_plant_rx) = oneshot::channel::<()>();
        let plant = {
            let session = test_session.clone();
            let cell = cell.clone();
            let commands = commands.clone();
            let position = position.clone();
            let control = control.clone();
            tokio::spawn(async move {
                let cam = CameraId::new("d455").unwrap();
                let obs_key = keys::observation(&cell, &cam).unwrap();
                let robot_key = keys::robot_state(&cell, &RobotId::new("ur5").unwrap()).unwrap();
                let target_key = keys::target(&cell).unwrap();
                let mut interval = tokio::time::interval(Duration::from_secs_f64(PERIOD_S));
                interval.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
                let mut seq = 0u64;
                let mut last_applied_seq = None;
                loop {
                    tokio::select! {
                        biased;
                        _ = &mut stop_plant_rx => break,
                        _ = interval.tick() => {}
                    }
                    // Apply the newest command if it is still valid, as the
                    // robot edge does; a command is applied for one tick only.
                    let latest = commands.lock().unwrap().last().cloned();
                    let u = match latest {
                        Some(cmd)
                            if cmd.valid_until_ns >= now_ns()
                                && last_applied_seq != Some(cmd.header.seq) =>
                        {
                            last_applied_seq = Some(cmd.header.seq);
                            Vector3::from_column_slice(&cmd.velocity_mps)
                        }
                        _ => Vector3::zeros(),
                    };
                    let r = {
                        let mut p = position.lock().unwrap();
                        *p += u * PERIOD_S;
                        *p
                    };
                    let robot = encode(&robot_message(seq, &r, &u)).unwrap();
                    session.put(&robot_key, robot).await.unwrap();
                    let injected = {
                        let mut inject = control.inject.lock().unwrap();
                        if inject.is_empty() { None } else { Some(inject.remove(0)) }
                    };
                    if let Some(bytes) = injected {
                        session.put(&obs_key, bytes).await.unwrap();
                    } else if !control.stop_observations.load(Ordering::SeqCst) {
                        let filled = if control.fill_from_prediction.load(Ordering::SeqCst) {
                            FilledFrom::Prediction { model: ModelId::new("spn-1").unwrap(), seq }
                        } else {
                            FilledFrom::None
                        };
                        let obs = encode(&observation_message(seq, &r, filled)).unwrap();
                        session.put(&obs_key, obs).await.unwrap();
                    }
                    // The target is repeated so that it reaches the planner
                    // whenever its subscriber is matched; an unchanged target
                    // does not restart anything.
                    if seq % 10 == 0 {
                        session.put(&target_key, encode(&target_message(seq)).unwrap()).await.unwrap();
                    }
                    seq += 1;
                }
            })
        };

        Self {
            cell,
            planner_session,
            test_session,
            commands,
            statuses,
            arrived,
            position,
            control,
            stop_plant: Some(stop_plant),
            plant: Some(plant),
            stop_node: Some(stop_node),
            node: Some(node),
            _subscribers: vec![command_sub, status_sub],
        }
    }

    /// Waits until a status satisfies `pred`; returns it.
    async fn wait_status(&self, what: &str, pred: impl Fn(&PlannerStatus) -> bool) -> PlannerStatus {
        within(what, async {
            loop {
                // Registered before the check, so an arrival in between wakes it.
                let arrival = self.arrived.notified();
                if let Some(st) = self.statuses.lock().unwrap().iter().find(|s| pred(s)).cloned() {
                    return st;
                }
                arrival.await;
            }
        })
        .await
    }

    async fn wait_commands(&self, what: &str, after_seq: u64, count: usize) -> Vec<VelocityCommand> {
        within(what, async {
            loop {
                let arrival = self.arrived.notified();
                let got: Vec<_> = self
                    .commands
                    .lock()
                    .unwrap()
                    .iter()
                    .filter(|c| c.header.seq > after_seq)
                    .cloned()
                    .collect();
                if got.len() >= count {
                    return got;
                }
                arrival.await;
            }
        })
        .await
    }

    fn last_status_seq(&self) -> u64 {
        self.statuses.lock().unwrap().iter().map(|s| s.header.seq).max().unwrap_or(0)
    }

    async fn stop(mut self) -> NodeSummary {
        if let Some(tx) = self.stop_plant.take() {
            let _ = tx.send(());
        }
        if let Some(plant) = self.plant.take() {
            within("plant stops", plant).await.unwrap();
        }
        if let Some(tx) = self.stop_node.take() {
            let _ = tx.send(());
        }
        let summary = within("node stops", self.node.take().unwrap()).await.unwrap().unwrap();
        within("close planner session", self.planner_session.close()).await.unwrap();
        within("close test session", self.test_session.close()).await.unwrap();
        summary
    }
}

/// Every tick's command arrived exactly once: the seqs are 0..n without a gap.
fn assert_no_tick_without_command(commands: &[VelocityCommand]) {
    let mut seqs: Vec<u64> = commands.iter().map(|c| c.header.seq).collect();
    seqs.sort_unstable();
    let n = seqs.len() as u64;
    assert!(n > 0);
    let first = seqs[0];
    assert_eq!(
        seqs,
        (first..first + n).collect::<Vec<_>>(),
        "a tick went without a command (or one was repeated)"
    );
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn converges_on_a_linear_plant_then_holds_still() {
    let dir = std::env::temp_dir().join(format!("planner-node-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let log_path = dir.join("converge.jsonl");
    let log = RunLog::create(&log_path, 1).unwrap();
    let h = Harness::start("node-converge", Some(log), PlantControl::default()).await;

    let converged = h
        .wait_status("converged", |s| s.state == PlannerState::Converged)
        .await;
    assert!(converged.error_norm.unwrap() < DONE_THRESHOLD, "{converged:?}");
    assert!(converged.q3.is_finite());
    let r_done = *h.position.lock().unwrap();
    // ‖J·(r − r*)‖ < threshold; J has σ_min well above 0.5 here.
    let r_star = r0() + target_displacement();
    assert!((r_done - r_star).norm() < 5e-3, "r = {r_done:?}, r* = {r_star:?}");

    // Then it holds still: every later command is zero.
    let later = h.wait_commands("commands after convergence", converged.header.seq, 15).await;
    for c in &later {
        assert_eq!(c.velocity_mps, vec![0.0; 3], "moved after convergence: {c:?}");
        assert!(c.valid_until_ns > c.header.stamp_ns);
    }
    let r_after = *h.position.lock().unwrap();
    assert!((r_after - r_done).norm() < 1e-12);
    let commands = h.commands.lock().unwrap().clone();
    assert_no_tick_without_command(&commands);
    let summary = h.stop().await;
    assert_eq!(summary.node.run_log_errors, 0);

    // The run log has one parseable line per tick, and the ticks that ran
    // the core carry its TickLog.
    let text = std::fs::read_to_string(&log_path).unwrap();
    let records: Vec<RunLogRecord> = text.lines().map(|l| serde_json::from_str(l).unwrap()).collect();
    assert_eq!(records.len() as u64, summary.node.ticks);
    for (i, rec) in records.iter().enumerate() {
        assert_eq!(rec.seq, i as u64);
    }
    assert!(records.iter().any(|r| r.state == PlannerState::Converged && r.core.is_some()));
    let _ = std::fs::remove_dir_all(&dir);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn missing_observations_fall_back_within_one_tick_and_every_tick_commands() {
    let h = Harness::start("node-missing", None, PlantControl::default()).await;
    h.wait_status("servoing on observations", |s| {
        s.state == PlannerState::Servoing && s.fallback == FallbackState::None
    })
    .await;
    h.control.stop_observations.store(true, Ordering::SeqCst);
    let stopped_at = h.last_status_seq();

    // The blind stop comes after max_blind_s of dead reckoning.
    let blind = h.wait_status("blind stop", |s| s.state == PlannerState::BlindStop).await;
    let statuses: Vec<PlannerStatus> = h
        .statuses
        .lock()
        .unwrap()
        .iter()
        .filter(|s| s.header.seq > stopped_at)
        .cloned()
        .collect();
    // One observation may still have been in flight when the plant stopped;
    // from the tick after that, every tick is a fallback.
    for s in statuses.iter().filter(|s| s.header.seq > stopped_at + 1) {
        assert_ne!(s.fallback, FallbackState::None, "fresh observation after the stop: {s:?}");
    }
    assert!(
        statuses.iter().any(|s| s.state == PlannerState::Servoing
            && s.fallback == FallbackState::Missing
            && s.solver != shapeservo_protocol::SolverOutcome::NotRun),
        "no dead-reckoned servoing tick"
    );
    // The blind limit counts from the last real observation's capture, `blind_for_s`
    // from the tick that used it: up to one period and the transport's latency later.
    assert!(blind.blind_for_s > 0.4 - 2.0 * PERIOD_S, "{blind:?}");

    let after_blind = h.wait_commands("commands in blind stop", blind.header.seq, 5).await;
    for c in &after_blind {
        assert_eq!(c.velocity_mps, vec![0.0; 3]);
    }
    let commands = h.commands.lock().unwrap().clone();
    assert_no_tick_without_command(&commands);
    let summary = h.stop().await;
    assert!(summary.node.safe_actions > 0);
}

fn raw_observation(seq: u64, mutate: impl FnOnce(&mut Observation)) -> Vec<u8> {
    let mut obs = observation_message(seq, &r0(), FilledFrom::None);
    mutate(&mut obs);
    // postcard directly: `encode` refuses to send what a peer would reject.
    postcard::to_stdvec(&obs).unwrap()
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn bad_observations_are_rejected_counted_and_not_acted_on() {
    let h = Harness::start("node-bad", None, PlantControl::default()).await;
    let before = h
        .wait_status("servoing", |s| s.state == PlannerState::Servoing)
        .await;
    assert_eq!(before.rejected_observations, 0);

    // NaN features, features of the wrong length for their spec, a valid
    // message of another spec's dimension, and plain garbage.
    let bad = vec![
        raw_observation(1_000, |o| o.features[2] = f64::NAN),
        raw_observation(1_001, |o| o.features.truncate(5)),
        encode(&{
            let mut o = observation_message(1_002, &r0(), FilledFrom::None);
            o.features.truncate(5);
            o.feature_spec = FeatureSpecRef { hash: SPEC.hash, dim: 5 };
            o
        })
        .unwrap(),
        vec![1, 3, 0xff, 0x00],
    ];
    let n_bad = bad.len() as u64;
    *h.control.inject.lock().unwrap() = bad;
    let seen = h
        .wait_status("rejections counted", |s| s.rejected_observations >= n_bad)
        .await;
    assert_eq!(seen.rejected_observations, n_bad);

    // The loop went on: fresh commands keep coming, each with its own
    // deadline one validity after its own stamp, never a repeat of an old one.
    let after = h.wait_commands("commands after the rejections", seen.header.seq, 10).await;
    let validity_ns = (VALIDITY_S * 1e9) as u64;
    let mut previous_deadline = 0;
    for c in &after {
        assert!(c.velocity_mps.iter().all(|v| v.is_finite()));
        let slack = c.valid_until_ns.abs_diff(c.header.stamp_ns + validity_ns);
        assert!(slack < 1_000_000, "validity off by {slack} ns: {c:?}");
        assert!(c.valid_until_ns > previous_deadline, "deadline repeated: {c:?}");
        previous_deadline = c.valid_until_ns;
    }
    // No command answers a rejected observation.
    let commands = h.commands.lock().unwrap().clone();
    assert!(commands.iter().all(|c| c.observation_seq < 1_000));
    assert_no_tick_without_command(&commands);
    let summary = h.stop().await;
    assert_eq!(summary.inbox.observation_decode_errors, 3);
    assert_eq!(summary.node.spec_mismatches, 1);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn predictor_liveliness_loss_gives_predictor_down() {
    let control = PlantControl::default();
    control.fill_from_prediction.store(true, Ordering::SeqCst);
    let h = Harness::start("node-predictor", None, control).await;
    let token_key = keys::alive(&h.cell, Role::Predictor, &node("predictor-1")).unwrap();
    let token = within("declare predictor token", h.test_session.liveliness().declare_token(&token_key))
        .await
        .unwrap();
    let model_key = keys::model_active(&shapeservo_protocol::PredictorId::new("gpu0").unwrap()).unwrap();
    let active = samples::active_model();
    let model_id = active.info.id.clone();

    // Filled observations are used as they are while the predictor lives.
    h.wait_status("filled observations used", |s| {
        s.state == PlannerState::Servoing && s.fallback == FallbackState::None
    })
    .await;
    within("put active model", h.test_session.put(&model_key, encode(&active).unwrap()))
        .await
        .unwrap();
    h.wait_status("model reported", |s| s.predictor_model.as_ref() == Some(&model_id))
        .await;

    within("drop predictor token", token.undeclare()).await.unwrap();
    let down = h
        .wait_status("predictor down", |s| s.fallback == FallbackState::PredictorDown)
        .await;
    assert_eq!(down.predictor_model, None, "a dead predictor's model is not reported");
    let commands = h.commands.lock().unwrap().clone();
    assert_no_tick_without_command(&commands);
    h.stop().await;
}

/// While the planner dead-reckons past a held shape, its commands still answer that
/// observation: the predictor pairs a command with the observation it names, and only a
/// prediction from the held shape can end the hold.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn commands_answer_held_observations_too() {
    let h = Harness::start("node-hold-seq", None, PlantControl::default()).await;
    h.wait_status("servoing on observations", |s| s.state == PlannerState::Servoing && s.fallback == FallbackState::None)
        .await;
    let base = 1_000_000;
    {
        let mut inject = h.control.inject.lock().unwrap();
        for i in 0..5 {
            inject.push(raw_observation(base + i, |o| o.filled_from = FilledFrom::Hold));
        }
    }
    let held = h.wait_status("dead reckoning on a stale hold", |s| s.fallback == FallbackState::StaleHold).await;
    let commands = h.wait_commands("commands of the held ticks", held.header.seq.saturating_sub(1), 1).await;
    let answered: Vec<u64> = commands.iter().map(|c| c.observation_seq).collect();
    assert!(answered.iter().any(|s| (base..base + 5).contains(s)), "commands answered {answered:?}");
    h.stop().await;
}
