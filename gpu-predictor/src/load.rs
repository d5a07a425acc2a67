//! A load test of the predictor service: one service for many simulated cells, each
//! publishing a tick's observation, robot state and command at a fixed rate over Zenoh
//! on loopback, as the camera, robot and planner of a cell would.
//!
//! Measured per run:
//! - latency: from the tick's last input (the command) being put to its prediction
//!   arriving at the cell, p50 and p99 over every answered tick;
//! - dropped as stale: ticks the service replaced by a newer tick of the same cell
//!   before they ran (latest-only queue), and ticks never answered;
//! - memory: the process's resident set size after the warm-up and at the end.

use std::collections::HashMap;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use shapeservo_protocol::{
    CameraId, CellId, FeatureSpecRef, FilledFrom, Header, MessageKind, NodeId, Observation, Prediction, PredictorId,
    RobotId, RobotMode, RobotState, SafetyCounters, VelocityCommand, decode, encode, keys,
};
use tch::Device;
use tokio::sync::oneshot;

use crate::node::{ServiceConfig, ServiceCounters, run_service};
use crate::{PredictInput, PredictorError, Result, Sample, SpnConfig, WorkerOptions};

/// What to load the service with.
#[derive(Debug, Clone)]
pub struct LoadConfig {
    pub cells: usize,
    pub rate_hz: f64,
    pub duration: Duration,
    /// N of the shapes (64 for curves).
    pub n_points: usize,
    pub device: Device,
    pub max_batch: usize,
}

/// What a run measured.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct LoadReport {
    pub cells: usize,
    pub rate_hz: f64,
    pub seconds: f64,
    pub ticks_sent: u64,
    pub predictions_received: u64,
    pub p50_ms: f64,
    pub p99_ms: f64,
    pub max_ms: f64,
    /// Ticks the service replaced by a newer one of the same cell before they ran.
    pub superseded: u64,
    /// Ticks sent and never answered (superseded ones included).
    pub unanswered: u64,
    /// unanswered / ticks_sent.
    pub dropped_fraction: f64,
    pub failures: u64,
    /// Resident set size after the warm-up and at the end, MiB (Linux; 0 elsewhere).
    pub rss_start_mib: f64,
    pub rss_end_mib: f64,
    /// Resident set size every 10 s of the run, MiB.
    pub rss_every_10s_mib: Vec<f64>,
}

/// The process's resident set size in MiB, from /proc (0 where there is none).
pub fn rss_mib() -> f64 {
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("VmRSS:"))
                .and_then(|l| l.split_whitespace().nth(1).and_then(|v| v.parse::<f64>().ok()))
        })
        .map_or(0.0, |kib| kib / 1024.0)
}

fn shape(n: usize, cell: usize, tick: u64) -> Vec<[f64; 3]> {
    let phase = tick as f64 * 0.01 + cell as f64;
    (0..n).map(|i| [i as f64 * 0.005, 0.02 * phase.sin(), 0.5 - 0.002 * i as f64]).collect()
}

fn untrained_package(n: usize, device: Device) -> Result<Vec<u8>> {
    let canary = Sample {
        input: PredictInput { c_k: shape(n, 0, 0), r_k: [0.55, 0.0, 0.45], u_k: [0.01, 0.0, 0.0] },
        c_next: shape(n, 0, 1),
    };
    // An untrained network costs the same per inference as a trained one.
    crate::train::untrained(&SpnConfig::new("centerline", n), canary, 1, device)?.to_bytes()
}

fn id<T>(made: std::result::Result<T, shapeservo_protocol::IdError>) -> Result<T> {
    made.map_err(|e| PredictorError::Protocol(e.to_string()))
}

fn key(made: std::result::Result<zenoh::key_expr::OwnedKeyExpr, shapeservo_protocol::keys::KeyError>) -> Result<zenoh::key_expr::OwnedKeyExpr> {
    made.map_err(|e| PredictorError::Protocol(e.to_string()))
}

fn p(sorted: &[f64], q: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    sorted[((sorted.len() - 1) as f64 * q).round() as usize]
}

/// Runs the service on `service` and the cells on `driver` (two sessions linked on
/// loopback) for `config.duration`, and reports.
pub async fn run(service: Arc<zenoh::Session>, driver: zenoh::Session, config: &LoadConfig) -> Result<LoadReport> {
    if config.cells == 0 || !(config.rate_hz > 0.0 && config.rate_hz <= 1000.0) {
        return Err(PredictorError::InvalidConfig("need at least one cell and a rate in (0, 1000] Hz".into()));
    }
    let cells: Vec<CellId> = (0..config.cells).map(|i| id(CellId::new(format!("load{i}")))).collect::<Result<_>>()?;
    let node_id = id(NodeId::new("load-predictor"))?;
    let counters = Arc::new(ServiceCounters::default());
    let (stop, stopped) = oneshot::channel::<()>();
    let package = untrained_package(config.n_points, config.device)?;
    let service_task = {
        let service_config = ServiceConfig {
            cells: cells.clone(),
            predictor_id: id(PredictorId::new("load"))?,
            node_id: node_id.clone(),
            device: config.device,
            worker: WorkerOptions { max_batch: config.max_batch, warm_up_iterations: 3, ..WorkerOptions::default() },
        };
        let counters = counters.clone();
        tokio::spawn(async move {
            run_service(&service, &package, service_config, counters, async {
                let _ = stopped.await;
            })
            .await
        })
    };
    // Ready once every cell's liveliness token is up.
    for cell in &cells {
        let alive = key(keys::alive(cell, keys::Role::Predictor, &node_id))?;
        let deadline = Instant::now() + Duration::from_secs(60);
        loop {
            let replies = driver.liveliness().get(&alive).await.map_err(|e| PredictorError::Transport(e.to_string()))?;
            if replies.recv_async().await.is_ok() {
                break;
            }
            if Instant::now() > deadline {
                return Err(PredictorError::Transport(format!("the service never announced {cell}")));
            }
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
    }

    // Send times of the commands, by (cell, tick), and the latencies measured.
    let sent: Arc<Mutex<HashMap<(usize, u64), Instant>>> = Arc::new(Mutex::new(HashMap::new()));
    let latencies: Arc<Mutex<Vec<f64>>> = Arc::new(Mutex::new(Vec::new()));
    let mut subscribers = Vec::new();
    for (index, cell) in cells.iter().enumerate() {
        let (sent, latencies) = (sent.clone(), latencies.clone());
        let sub = driver
            .declare_subscriber(key(keys::prediction(cell))?)
            .callback(move |sample| {
                let arrived = Instant::now();
                if let Ok(p) = decode::<Prediction>(&sample.payload().to_bytes()) {
                    let start = sent.lock().ok().and_then(|mut s| s.remove(&(index, p.from_seq)));
                    if let (Some(start), Ok(mut l)) = (start, latencies.lock()) {
                        l.push(arrived.duration_since(start).as_secs_f64() * 1e3);
                    }
                }
            })
            .await
            .map_err(|e| PredictorError::Transport(e.to_string()))?;
        subscribers.push(sub);
    }

    let camera = id(CameraId::new("cam"))?;
    let robot = id(RobotId::new("arm"))?;
    let sender = id(NodeId::new("load-cell"))?;
    let mut publishers = Vec::new();
    for cell in &cells {
        let declare = |k: zenoh::key_expr::OwnedKeyExpr| driver.declare_publisher(k);
        publishers.push((
            declare(key(keys::robot_state(cell, &robot))?).await.map_err(|e| PredictorError::Transport(e.to_string()))?,
            declare(key(keys::observation(cell, &camera))?).await.map_err(|e| PredictorError::Transport(e.to_string()))?,
            declare(key(keys::command(cell))?).await.map_err(|e| PredictorError::Transport(e.to_string()))?,
        ));
    }
    let enc = |e: shapeservo_protocol::EncodeError| PredictorError::Protocol(e.to_string());
    let period = Duration::from_secs_f64(1.0 / config.rate_hz);
    let started = Instant::now();
    let rss_start = rss_mib();
    let mut ticker = tokio::time::interval(period);
    ticker.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    let mut tick = 0u64;
    let mut ticks_sent = 0u64;
    let mut rss_samples = Vec::new();
    while started.elapsed() < config.duration {
        ticker.tick().await;
        tick += 1;
        if started.elapsed().as_secs() / 10 >= rss_samples.len() as u64 {
            rss_samples.push(rss_mib());
        }
        for (index, (state_pub, obs_pub, cmd_pub)) in publishers.iter().enumerate() {
            let state = RobotState {
                header: Header::new(MessageKind::RobotState, tick, sender.clone()),
                robot: robot.clone(),
                mode: RobotMode::Running,
                position_m: [0.55, 0.0, 0.45],
                applied_velocity_mps: [0.01, 0.0, 0.0],
                last_command_seq: Some(tick.saturating_sub(1)),
                safety: SafetyCounters::default(),
                events: Vec::new(),
            };
            let obs = Observation {
                frame: shapeservo_protocol::Frame::Camera,
                header: Header::new(MessageKind::Observation, tick, sender.clone()),
                camera: camera.clone(),
                capture_stamp_ns: shapeservo_protocol::now_ns(),
                usable: true,
                points: shape(config.n_points, index, tick),
                visible: vec![true; config.n_points],
                filled_from: FilledFrom::None,
                feature_spec: FeatureSpecRef { hash: 1, dim: 0 },
                features: Vec::new(),
            };
            let cmd = VelocityCommand {
                header: Header::new(MessageKind::VelocityCommand, tick, sender.clone()),
                velocity_mps: vec![0.01, 0.0, 0.0],
                valid_until_ns: u64::MAX,
                observation_seq: tick,
            };
            let transport = |e: zenoh::Error| PredictorError::Transport(e.to_string());
            state_pub.put(encode(&state).map_err(enc)?).await.map_err(transport)?;
            obs_pub.put(encode(&obs).map_err(enc)?).await.map_err(transport)?;
            if let Ok(mut s) = sent.lock() {
                s.insert((index, tick), Instant::now());
            }
            cmd_pub.put(encode(&cmd).map_err(enc)?).await.map_err(transport)?;
            ticks_sent += 1;
        }
    }
    // Let the last predictions arrive.
    tokio::time::sleep(Duration::from_millis(500)).await;
    let seconds = started.elapsed().as_secs_f64();
    let rss_end = rss_mib();
    let _ = stop.send(());
    let summary = service_task.await.map_err(|_| PredictorError::WorkerStopped)??;
    drop(subscribers);
    let mut l = latencies.lock().map(|l| l.clone()).unwrap_or_default();
    l.sort_by(f64::total_cmp);
    let received = l.len() as u64;
    let unanswered = ticks_sent.saturating_sub(received);
    Ok(LoadReport {
        cells: config.cells,
        rate_hz: config.rate_hz,
        seconds,
        ticks_sent,
        predictions_received: received,
        p50_ms: p(&l, 0.5),
        p99_ms: p(&l, 0.99),
        max_ms: l.last().copied().unwrap_or(f64::NAN),
        superseded: summary.superseded,
        unanswered,
        dropped_fraction: unanswered as f64 / ticks_sent.max(1) as f64,
        failures: summary.failures,
        rss_start_mib: rss_start,
        rss_end_mib: rss_end,
        rss_every_10s_mib: rss_samples,
    })
}
