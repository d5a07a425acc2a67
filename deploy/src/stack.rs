//! `shapeservo demo`: the whole system on one machine, over Zenoh on loopback.
//!
//! A Zenoh router and one client session per node, all in this process: the robot edge
//! with the simulated cable, the camera edge rendering the robot's world (`remote-sim`),
//! the planner, and an operator session that demonstrates the target, publishes it,
//! places the occluder over the cable for a stretch of servoing (`@sim/occluder`), and
//! watches the planner until it converges.
//! Every node is the library behind its binary (`run_node` of each crate), so what runs
//! here is what runs on three lab machines; only the transport is loopback.

use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use anyhow::Context;
use nalgebra::Vector3;
use shapeservo_cell::metrics;
use shapeservo_edge_camera::node::{NodeConfig as CameraConfig, NodeCounters, NodeSource};
use shapeservo_edge_robot::{DriverConfig, NodeConfig as RobotConfig, SimDriver};
use shapeservo_planner::node::{EpochClock, NodeConfig as PlannerNodeConfig, RunLog};
use shapeservo_protocol::keys::{self, Role};
use shapeservo_protocol::session::{Mode, ZenohArgs};
use shapeservo_protocol::{
    CellId, FallbackState, FilledFrom, Header, MessageKind, Observation, OccluderRect, PlannerState, PlannerStatus, RobotState,
    NodeId, RobotId, SimOccluder, Target, decode, encode,
};
use shapeservo_sim::{Camera, ObjectKind, OccluderSchedule, Scenario, World};
use tokio::sync::oneshot;

/// What to run.
#[derive(Debug, Clone)]
pub struct StackConfig {
    /// Where the run log, summary and plot go (created).
    pub out_dir: PathBuf,
    /// Control rate of the robot edge and the planner (the paper's 10 Hz).
    pub rate_hz: f64,
    /// Give up after this many planner ticks.
    pub max_ticks: u64,
    /// The occluder covers part of the cable during this window of servoing time,
    /// counted from the first servo tick, s.
    pub occlusion_servo_s: std::ops::Range<f64>,
    /// Gripper offset of the demonstrated target, m.
    pub target_offset_m: Vector3<f64>,
    /// The convergence threshold as a fraction of the initial error.
    pub threshold_fraction: f64,
    /// The predictor service, run as its own process; none: hidden points are held.
    pub predictor: Option<PredictorProcess>,
}

/// How to start the predictor node: its program (`gpu-predictor`) and the model package
/// it serves first.
#[derive(Debug, Clone, PartialEq)]
pub struct PredictorProcess {
    pub program: PathBuf,
    pub model: PathBuf,
}

/// A child process that is killed when this is dropped, so that an error anywhere in the
/// demo never leaves a predictor behind.
struct ChildGuard(std::process::Child);

impl Drop for ChildGuard {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

fn spawn_predictor(p: &PredictorProcess, cell: &CellId, endpoint: &str) -> anyhow::Result<ChildGuard> {
    let child = std::process::Command::new(&p.program)
        .arg("--model")
        .arg(&p.model)
        .args(["--cell", cell.as_str(), "--mode", "client", "--connect", endpoint, "--no-multicast-scouting"])
        .env("RUST_LOG", std::env::var("RUST_LOG").unwrap_or_else(|_| "warn".into()))
        // One machine runs every node here: libtorch's thread pool would otherwise take
        // every core (and spin on it) away from the camera edge and the planner.
        .env("OMP_NUM_THREADS", std::env::var("OMP_NUM_THREADS").unwrap_or_else(|_| "1".into()))
        .stdin(std::process::Stdio::null())
        .spawn()
        .with_context(|| format!("cannot start the predictor {}", p.program.display()))?;
    Ok(ChildGuard(child))
}

impl Default for StackConfig {
    fn default() -> Self {
        Self {
            out_dir: PathBuf::from("runs/demo"),
            rate_hz: 1.0 / shapeservo_cell::CONTROL_PERIOD_S,
            max_ticks: 600,
            occlusion_servo_s: 1.0..2.5,
            target_offset_m: Vector3::new(-0.04, 0.03, -0.03),
            threshold_fraction: 0.05,
            predictor: None,
        }
    }
}

/// One planner tick as the operator sees it, for progress display.
#[derive(Debug, Clone, PartialEq)]
pub struct ProgressLine {
    pub tick: u64,
    /// The robot edge's simulated time, s.
    pub sim_time_s: f64,
    pub state: PlannerState,
    pub error: Option<f64>,
    pub fallback: FallbackState,
    /// How the newest observation was filled (`none`, `prediction`, `hold`), and how much
    /// of it the camera saw.
    pub filled_from: &'static str,
    pub visible_fraction: f64,
    /// The model serving predictions, when a predictor is alive.
    pub model: Option<String>,
}

/// The end of a run, with the paper's §VII-F metrics.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct StackSummary {
    pub converged: bool,
    /// ‖s* − s_0‖ when the target was accepted, and ‖s* − s_k‖ at the end.
    pub initial_error: f64,
    pub final_error: f64,
    pub threshold: f64,
    /// T_max: planner ticks from the accepted target to convergence (exploration included).
    pub t_max_ticks: u64,
    /// Ticks spent exploring for Ĵ_0.
    pub exploration_ticks: u64,
    /// t_d: ticks from the start of servoing until the error is 10 % of its start value.
    pub t_d_ticks: Option<u64>,
    /// t_s: ticks from there until the threshold.
    pub t_s_ticks: Option<u64>,
    /// d_eff: distance the end effector travelled, m.
    pub d_eff_m: f64,
    /// Planner ticks whose newest observation was partly hidden.
    pub occluded_ticks: u64,
    /// Planner ticks in each fallback state other than `None`.
    pub fallback_ticks: u64,
    /// Planner ticks that saw no new observation (sequence gaps in the planner's status).
    pub missing_status_ticks: u64,
    /// Planner ticks whose newest observation was filled from a prediction.
    pub prediction_filled_ticks: u64,
    pub run_log: PathBuf,
    pub plot: Option<PathBuf>,
    /// Error and occlusion per planner tick from the accepted target on.
    pub trace: Vec<TracePoint>,
}

/// One planner tick of the run.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct TracePoint {
    /// ‖s* − s_k‖, when the planner had a shape estimate that tick.
    pub error: Option<f64>,
    pub occluded: bool,
}

/// The demo's occluder: a 7.5 cm square between the camera and the cable, over 55 % of its
/// length and 40 % of the way to the camera, in `scenario`'s rest pose (about a third of
/// the cable hidden).
pub fn occluder_over_cable(scenario: &Scenario) -> anyhow::Result<OccluderRect> {
    let schedule = shapeservo_cell::OccluderSchedule::fixed(0..1, 0.55, 0.075, 0.4);
    let center = schedule
        .center_at(0, 0.0, &World::new(scenario)?, &Camera::new(scenario)?)?
        .context("the occluder's window starts at tick 0")?;
    Ok(OccluderRect { center_m: [center.x, center.y, center.z], width_m: schedule.size_m, height_m: schedule.size_m })
}

fn robot_config(scenario: &Scenario, rate_hz: f64, ids: &Ids) -> RobotConfig {
    // The governor's box lies 3 mm inside the sim's walls, the planner's 5 mm.
    RobotConfig {
        robot: ids.robot.clone(),
        node_id: ids.edge_robot.clone(),
        rate_hz,
        allowed_planner: Some(ids.planner.clone()),
        allowed_operator: Some(ids.operator.clone()),
        safety: shapeservo_cell::config::safety(scenario, 1.0 / rate_hz),
        driver: DriverConfig::Sim { scenario_file: None, object: Some(ObjectKind::Cable) },
    }
}

fn planner_config(scenario: &Scenario, rate_hz: f64, threshold: f64) -> PlannerNodeConfig {
    let workspace = shapeservo_cell::config::planner_workspace(scenario);
    PlannerNodeConfig {
        planner: shapeservo_cell::config::planner(1.0 / rate_hz, threshold, workspace),
        feature_spec: None,
        initial_jacobian: None,
        max_robot_state_age_s: 3.0 / rate_hz,
        run_log_flush_every: 10,
    }
}

/// The ids of the demo's cell and nodes.
struct Ids {
    cell: CellId,
    robot: RobotId,
    edge_robot: NodeId,
    planner: NodeId,
    operator: NodeId,
}

impl Ids {
    fn new() -> anyhow::Result<Self> {
        Ok(Self {
            cell: CellId::new("demo")?,
            robot: RobotId::new("robot")?,
            edge_robot: NodeId::new("edge-robot")?,
            planner: NodeId::new("planner")?,
            operator: NodeId::new("operator-cli")?,
        })
    }
}

fn free_port() -> anyhow::Result<u16> {
    Ok(std::net::TcpListener::bind("127.0.0.1:0")?.local_addr()?.port())
}

async fn open(args: ZenohArgs, what: &str) -> anyhow::Result<zenoh::Session> {
    args.open().await.with_context(|| format!("opening the {what} session"))
}

/// Waits up to `limit` until `key`'s liveliness token is visible from `session`; `what`
/// names the node in the error.
pub async fn wait_alive(session: &zenoh::Session, key: &zenoh::key_expr::OwnedKeyExpr, what: &str, limit: Duration) -> anyhow::Result<()> {
    let deadline = tokio::time::Instant::now() + limit;
    loop {
        let replies = session.liveliness().get(key).timeout(Duration::from_millis(500)).await.map_err(anyhow::Error::msg)?;
        if replies.recv_async().await.is_ok() {
            return Ok(());
        }
        anyhow::ensure!(tokio::time::Instant::now() < deadline, "the {what} did not come up within {limit:?}");
        tokio::time::sleep(Duration::from_millis(100)).await;
    }
}

/// The newest observation and robot state, and the distance travelled, as the operator's
/// subscribers see them.
#[derive(Debug, Default)]
struct Seen {
    observation: Option<(FilledFrom, f64)>,
    sim_time_s: f64,
    last_position: Option<Vector3<f64>>,
    travelled_m: f64,
}

/// Runs the demo, calling `progress` once per planner tick.
pub async fn run(config: &StackConfig, mut progress: impl FnMut(&ProgressLine)) -> anyhow::Result<StackSummary> {
    std::fs::create_dir_all(&config.out_dir).with_context(|| format!("cannot create {}", config.out_dir.display()))?;
    anyhow::ensure!(
        config.occlusion_servo_s.start >= 0.0 && config.occlusion_servo_s.end >= config.occlusion_servo_s.start,
        "the occlusion window must not start before servoing or end before it starts, got {:?}",
        config.occlusion_servo_s
    );
    // The default cable, without its sweeping occluder: this run places the occluder itself.
    let mut scenario = Scenario::default_for(ObjectKind::Cable);
    scenario.occluder.schedule = OccluderSchedule::Off;
    let occluder = occluder_over_cable(&scenario)?;
    let demo = shapeservo_cell::demonstrate(&scenario, &CameraConfig::for_sim(&scenario), config.target_offset_m, 1.0 / config.rate_hz)?;
    let target_obs = demo.target.clone();
    let demonstrated_error = demo.initial_error();
    let threshold = config.threshold_fraction * demonstrated_error;

    // The router, and one client per node, as on separate machines.
    let ids = Ids::new()?;
    let cell = ids.cell.clone();
    let port = free_port()?;
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let router = open(ZenohArgs::loopback(cell.clone(), Mode::Router, vec![endpoint.clone()], vec![]), "router").await?;
    let client = || ZenohArgs::loopback(cell.clone(), Mode::Client, vec![], vec![endpoint.clone()]);
    let robot_session = open(client(), "robot edge").await?;
    let camera_session = open(client(), "camera edge").await?;
    let planner_session = open(client(), "planner").await?;
    let operator = open(client(), "operator").await?;

    // The operator's view: planner status, the newest observation, the arm's travel.
    let robot_cfg = robot_config(&scenario, config.rate_hz, &ids);
    let camera_cfg = CameraConfig::for_sim(&scenario);
    let seen = Arc::new(Mutex::new(Seen::default()));
    let _obs_sub = {
        let seen = seen.clone();
        operator
            .declare_subscriber(keys::observation(&cell, &camera_cfg.camera)?)
            .callback(move |s| {
                if let Ok(obs) = decode::<Observation>(&s.payload().to_bytes()) {
                    lock(&seen).observation = Some((obs.filled_from.clone(), obs.visible_fraction()));
                }
            })
            .await
            .map_err(anyhow::Error::msg)?
    };
    let _state_sub = {
        let seen = seen.clone();
        operator
            .declare_subscriber(keys::robot_state(&cell, &robot_cfg.robot)?)
            .callback(move |s| {
                if let Ok(state) = decode::<RobotState>(&s.payload().to_bytes()) {
                    let r = Vector3::from(state.position_m);
                    let mut seen = lock(&seen);
                    if let Some(last) = seen.last_position {
                        seen.travelled_m += (r - last).norm();
                    }
                    seen.last_position = Some(r);
                }
            })
            .await
            .map_err(anyhow::Error::msg)?
    };
    let _world_sub = {
        let seen = seen.clone();
        operator
            .declare_subscriber(keys::world(&cell)?)
            .callback(move |s| {
                if let Ok(world) = decode::<shapeservo_protocol::WorldState>(&s.payload().to_bytes()) {
                    lock(&seen).sim_time_s = world.sim_time_s;
                }
            })
            .await
            .map_err(anyhow::Error::msg)?
    };
    let statuses = operator.declare_subscriber(keys::planner_status(&cell)?).await.map_err(anyhow::Error::msg)?;

    // The nodes.
    let mut stops = Vec::new();
    let mut shutdown = || {
        let (tx, rx) = oneshot::channel::<()>();
        stops.push(tx);
        async move {
            let _ = rx.await;
        }
    };
    let robot = {
        let (cell, cfg, session) = (cell.clone(), robot_cfg.clone(), robot_session.clone());
        let driver = SimDriver::from_scenario(&scenario)?;
        let stop = shutdown();
        tokio::spawn(async move { shapeservo_edge_robot::run_node(&session, &cell, &cfg, driver, stop).await.map(|_| ()).map_err(anyhow::Error::from) })
    };
    let camera = {
        let (cell, cfg, session) = (cell.clone(), camera_cfg.clone(), camera_session.clone());
        let source = NodeSource::RemoteSim(Box::new(Camera::new(&scenario)?));
        let stop = shutdown();
        tokio::spawn(async move {
            shapeservo_edge_camera::node::run_node(&session, &cell, &cfg, source, Arc::new(NodeCounters::default()), stop)
                .await
                .map(|_| ())
                .map_err(anyhow::Error::from)
        })
    };
    let run_log_path = config.out_dir.join("planner.jsonl");
    let planner = {
        let cfg = planner_config(&scenario, config.rate_hz, threshold);
        let run_log = RunLog::create(&run_log_path, cfg.run_log_flush_every)?;
        let (cell, session, id) = (cell.clone(), planner_session.clone(), ids.planner.clone());
        let stop = shutdown();
        tokio::spawn(async move {
            shapeservo_planner::node::run_node(&session, &cell, &id, cfg, EpochClock::new(), Some(run_log), stop)
                .await
                .map(|_| ())
                .map_err(anyhow::Error::from)
        })
    };
    // The predictor in its own process, as on its own machine; it declares itself alive
    // once its model is loaded and warm.
    let mut predictor = config.predictor.as_ref().map(|p| spawn_predictor(p, &cell, &endpoint)).transpose()?;
    for (role, name) in [(Role::Robot, "robot edge"), (Role::Camera, "camera edge"), (Role::Planner, "planner")] {
        wait_alive(&operator, &keys::alive_role(&cell, role)?, name, Duration::from_secs(20)).await?;
    }
    if let Some(child) = predictor.as_mut() {
        // Loading and warming a model takes longer than a node's start; a predictor that
        // exits meanwhile is reported at once.
        let key = keys::alive_role(&cell, Role::Predictor)?;
        let deadline = tokio::time::Instant::now() + Duration::from_secs(60);
        loop {
            if let Some(status) = child.0.try_wait()? {
                anyhow::bail!("the predictor exited ({status}) before it came up");
            }
            let replies = operator.liveliness().get(&key).timeout(Duration::from_millis(500)).await.map_err(anyhow::Error::msg)?;
            if replies.recv_async().await.is_ok() {
                break;
            }
            anyhow::ensure!(tokio::time::Instant::now() < deadline, "the predictor did not come up within 60 s");
            tokio::time::sleep(Duration::from_millis(200)).await;
        }
    }

    let target = Target {
        frame: target_obs.frame,
        header: Header::new(MessageKind::Target, 1, ids.operator.clone()),
        feature_spec: target_obs.feature_spec,
        features: target_obs.features.clone(),
        points: target_obs.points.clone(),
        tolerance: Some(threshold),
    };
    let target_key = keys::target(&cell)?;
    let target_bytes = encode(&target)?;
    operator
        .put(&target_key, target_bytes.clone())
        .congestion_control(zenoh::qos::CongestionControl::Block)
        .await
        .map_err(anyhow::Error::msg)?;

    let occluder_key = keys::sim_occluder(&cell)?;
    let put = |key: zenoh::key_expr::OwnedKeyExpr, bytes: Vec<u8>| {
        let operator = operator.clone();
        async move { operator.put(&key, bytes).congestion_control(zenoh::qos::CongestionControl::Block).await.map_err(anyhow::Error::msg) }
    };
    let mut occluder_seq = 0;
    let outcome = watch(
        config,
        threshold,
        &statuses,
        &seen,
        &mut progress,
        || put(target_key.clone(), target_bytes.clone()),
        |cover| {
            occluder_seq += 1;
            let msg = SimOccluder {
                header: Header::new(MessageKind::SimOccluder, occluder_seq, ids.operator.clone()),
                occluder: cover.then(|| occluder.clone()),
            };
            let bytes = encode(&msg);
            let key = occluder_key.clone();
            async move { put(key, bytes?).await }
        },
    )
    .await;

    for stop in stops {
        let _ = stop.send(());
    }
    for (task, name) in [(robot, "robot edge"), (camera, "camera edge"), (planner, "planner")] {
        match tokio::time::timeout(Duration::from_secs(5), task).await {
            Ok(Ok(Ok(()))) => {}
            Ok(Ok(Err(e))) => tracing::warn!(node = name, error = %e, "node stopped with an error"),
            Ok(Err(e)) => tracing::warn!(node = name, error = %e, "node task failed"),
            Err(_) => tracing::warn!(node = name, "node did not stop within 5 s"),
        }
    }
    drop(predictor);
    for session in [operator, planner_session, camera_session, robot_session, router] {
        let _ = session.close().await;
    }
    let mut summary = outcome?;
    summary.run_log = run_log_path;
    let png = config.out_dir.join("error.png");
    match plot(&summary, &png) {
        Ok(()) => summary.plot = Some(png),
        Err(error) => tracing::warn!(%error, "no plot"),
    }
    let path = config.out_dir.join("summary.json");
    std::fs::write(&path, serde_json::to_string_pretty(&summary)?).with_context(|| format!("cannot write {}", path.display()))?;
    Ok(summary)
}

fn lock<T>(m: &Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    m.lock().unwrap_or_else(std::sync::PoisonError::into_inner)
}

/// Follows the planner's status until it converges or `max_ticks` pass, and computes the
/// metrics. `republish` sends the target again while the planner has not taken it.
async fn watch<R, RFut, O, OFut>(
    config: &StackConfig,
    threshold: f64,
    statuses: &zenoh::pubsub::Subscriber<zenoh::handlers::FifoChannelHandler<zenoh::sample::Sample>>,
    seen: &Mutex<Seen>,
    progress: &mut impl FnMut(&ProgressLine),
    republish: R,
    mut cover: O,
) -> anyhow::Result<StackSummary>
where
    R: Fn() -> RFut,
    RFut: std::future::Future<Output = anyhow::Result<()>>,
    O: FnMut(bool) -> OFut,
    OFut: std::future::Future<Output = anyhow::Result<()>>,
{
    let period = Duration::from_secs_f64(1.0 / config.rate_hz);
    let mut states: Vec<PlannerState> = Vec::new();
    let (mut servo_ticks, mut covering) = (0u64, false);
    let (mut occluded, mut fallback, mut missing, mut exploring) = (0u64, 0u64, 0u64, 0u64);
    let mut predicted = 0u64;
    let mut last_seq: Option<u64> = None;
    let mut started_travel: Option<f64> = None;
    let mut trace = Vec::new();
    let mut converged = false;
    let mut ticks = 0u64;
    while ticks < config.max_ticks {
        let sample = match tokio::time::timeout(period * 20, statuses.recv_async()).await {
            Ok(Ok(sample)) => sample,
            Ok(Err(_)) => anyhow::bail!("the planner status subscription closed"),
            Err(_) => anyhow::bail!("no planner status for {:?}", period * 20),
        };
        let Ok(status) = decode::<PlannerStatus>(&sample.payload().to_bytes()) else { continue };
        if let Some(last) = last_seq {
            missing += status.header.seq.saturating_sub(last + 1);
        }
        last_seq = Some(status.header.seq);
        let (filled_from, visible_fraction, travelled, sim_time_s) = {
            let s = lock(seen);
            let (f, v) = s.observation.clone().unwrap_or((FilledFrom::None, 0.0));
            (f, v, s.travelled_m, s.sim_time_s)
        };
        let accepted = started_travel.is_some() || status.error_norm.is_some();
        if !accepted {
            // The planner has not taken the target yet.
            if ticks % 10 == 9 {
                republish().await?;
            }
            ticks += 1;
            continue;
        }
        started_travel.get_or_insert(travelled);
        ticks += 1;
        let occluded_now = visible_fraction < 1.0;
        occluded += u64::from(occluded_now);
        predicted += u64::from(matches!(filled_from, FilledFrom::Prediction { .. }));
        fallback += u64::from(status.fallback != FallbackState::None);
        exploring += u64::from(status.state == PlannerState::Exploring);
        if matches!(status.state, PlannerState::Servoing | PlannerState::BlindStop) {
            servo_ticks += 1;
        }
        // The scripted occlusion, on servoing time.
        let servo_s = servo_ticks as f64 / config.rate_hz;
        let want_cover = servo_ticks > 0 && config.occlusion_servo_s.contains(&servo_s);
        if want_cover != covering {
            covering = want_cover;
            cover(covering).await?;
        }
        trace.push(TracePoint { error: status.error_norm, occluded: occluded_now });
        states.push(status.state);
        progress(&ProgressLine {
            tick: status.header.seq,
            sim_time_s,
            state: status.state,
            error: status.error_norm,
            fallback: status.fallback,
            filled_from: filled_from.label(),
            visible_fraction,
            model: status.predictor_model.as_ref().map(ToString::to_string),
        });
        if status.state == PlannerState::Converged {
            converged = true;
            break;
        }
    }
    if covering {
        cover(false).await?;
    }
    let travelled_total = lock(seen).travelled_m - started_travel.unwrap_or(0.0);
    let known: Vec<f64> = trace.iter().filter_map(|t| t.error).collect();
    let initial_error = known.first().copied().unwrap_or(f64::NAN);
    let final_error = known.last().copied().unwrap_or(f64::NAN);
    // t_d and t_s count from the first servo tick: from its error to 10 % of it, and
    // from there to convergence.
    // t_d and t_s count from the first servo tick, as in the experiments.
    let servo_errors: Vec<Option<f64>> = trace
        .iter()
        .zip(&states)
        .filter(|(_, state)| !matches!(state, PlannerState::Waiting | PlannerState::Exploring))
        .map(|(t, _)| t.error)
        .collect();
    let (t_d, t_s) = metrics::t_d_t_s(&servo_errors, threshold);
    Ok(StackSummary {
        converged,
        initial_error,
        final_error,
        threshold,
        t_max_ticks: trace.len() as u64,
        exploration_ticks: exploring,
        t_d_ticks: t_d,
        t_s_ticks: t_s,
        d_eff_m: travelled_total,
        occluded_ticks: occluded,
        fallback_ticks: fallback,
        missing_status_ticks: missing,
        prediction_filled_ticks: predicted,
        run_log: PathBuf::new(),
        plot: None,
        trace,
    })
}

const FONT: &str = "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf";

/// Writes ‖s* − s_k‖ over the planner's ticks as a PNG, log scale, with the occluded
/// ticks shaded and the threshold drawn.
pub fn plot(summary: &StackSummary, path: &Path) -> anyhow::Result<()> {
    use plotters::prelude::*;
    anyhow::ensure!(!summary.trace.is_empty(), "nothing to plot");
    static FONT_REGISTERED: std::sync::OnceLock<Result<(), String>> = std::sync::OnceLock::new();
    FONT_REGISTERED
        .get_or_init(|| {
            let font = std::fs::read(FONT)
                .map_err(|e| format!("the plot needs the DejaVu Sans font at {FONT} (Debian package fonts-dejavu-core): {e}"))?;
            // plotters keeps registered fonts for the life of the process.
            let font: &'static [u8] = Box::leak(font.into_boxed_slice());
            plotters::style::register_font("sans-serif", FontStyle::Normal, font)
                .map_err(|_| format!("{FONT} is not a usable font"))
        })
        .clone()
        .map_err(anyhow::Error::msg)?;

    let n = summary.trace.len() as f64;
    let errors = summary.trace.iter().filter_map(|t| t.error).filter(|e| *e > 0.0);
    let lo = errors.clone().fold(summary.threshold, f64::min).max(1e-9) * 0.5;
    let hi = errors.fold(summary.threshold, f64::max) * 2.0;
    let root = BitMapBackend::new(path, (1000, 500)).into_drawing_area();
    root.fill(&WHITE).map_err(anyhow::Error::msg)?;
    let mut chart = ChartBuilder::on(&root)
        .caption("shapeservo demo: feature error per planner tick (grey: occluded)", ("sans-serif", 20))
        .margin(12)
        .x_label_area_size(35)
        .y_label_area_size(70)
        .build_cartesian_2d(0.0..n, (lo..hi).log_scale())
        .map_err(anyhow::Error::msg)?;
    chart
        .configure_mesh()
        .x_desc("planner tick since the target")
        .y_desc("||s* - s_k||")
        .y_label_formatter(&|y| format!("{y:.1e}"))
        .label_style(("sans-serif", 14))
        .draw()
        .map_err(anyhow::Error::msg)?;
    let grey = RGBColor(215, 215, 215).filled();
    chart
        .draw_series(
            summary.trace.iter().enumerate().filter(|(_, t)| t.occluded).map(|(i, _)| {
                Rectangle::new([(i as f64, lo), (i as f64 + 1.0, hi)], grey)
            }),
        )
        .map_err(anyhow::Error::msg)?;
    chart
        .draw_series(LineSeries::new(
            summary.trace.iter().enumerate().filter_map(|(i, t)| t.error.filter(|e| *e > 0.0).map(|e| (i as f64, e))),
            BLUE.stroke_width(2),
        ))
        .map_err(anyhow::Error::msg)?;
    chart
        .draw_series(LineSeries::new([(0.0, summary.threshold), (n, summary.threshold)], RED.stroke_width(1)))
        .map_err(anyhow::Error::msg)?;
    root.present().map_err(anyhow::Error::msg)?;
    Ok(())
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use shapeservo_edge_camera::node::CameraPipeline;
    use shapeservo_edge_camera::{FrameSource, SimSource};
    use shapeservo_sim::OccluderState;

    fn occluder_state(world: &World, rect: &OccluderRect) -> OccluderState {
        world.occluder_facing_camera(nalgebra::Point3::from(rect.center_m), rect.width_m, rect.height_m)
    }

    #[test]
    fn the_occluder_hides_about_a_third_of_the_cable_and_the_camera_edge_sees_it() {
        let scenario = Scenario::default_for(ObjectKind::Cable);
        let rect = occluder_over_cable(&scenario).unwrap();
        let mut world = World::new(&scenario).unwrap();
        let state = occluder_state(&world, &rect);
        world.set_occluder_override(Some(state.clone()));
        world.step(Vector3::zeros(), 0.1).unwrap();
        let points = world.object_points(64).unwrap();
        let hidden = world.occluded(&points).iter().filter(|h| **h).count() as f64 / 64.0;
        assert!(hidden > 0.15 && hidden < 0.6, "hidden fraction {hidden}");
        world.set_occluder_override(None);
        assert!(world.occluded(&points).iter().all(|h| !h), "the schedule (off) did not come back");

        let mut source = SimSource::new(&scenario, 0.1, None).unwrap();
        let mut camera = CameraPipeline::new(&CameraConfig::for_sim(&scenario)).unwrap();
        let clear = camera.process(0, &source.next_frame().unwrap().unwrap()).unwrap();
        source.set_occluder(Some(state));
        let covered = camera.process(1, &source.next_frame().unwrap().unwrap()).unwrap();
        assert_eq!(clear.visible_fraction(), 1.0);
        assert!(covered.usable && covered.visible_fraction() < 0.85, "seen {}", covered.visible_fraction());
    }
}
