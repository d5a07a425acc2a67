//! The operator of the docker compose scenario (`deploy/compose/`): it drives the six
//! containers through the fault phases a lab sees and asserts each one, printing the
//! measured figure.
//!
//! `deploy/compose/scenario.sh` builds the images, starts the containers and runs
//! `shapeservo-compose-check run`; `shapeservo-compose-check scenario` prints the sim
//! scenario the containers are given, so that this program and the containers agree on
//! the world.
//!
//! It connects to the router through the port the router publishes on loopback, logged
//! in as the operator, and controls the containers with `docker` and `docker-compose`.

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::{Duration, Instant};

use anyhow::{Context, bail, ensure};
use clap::{Parser, Subcommand};
use nalgebra::Vector3;
use shapeservo_deploy::stack::{occluder_over_cable, wait_alive};
use shapeservo_protocol::session::{Mode, ZenohArgs};
use shapeservo_protocol::{
    CellId, FallbackState, Header, MessageKind, ModelAction, NodeId, Observation, PlannerState, PlannerStatus, Prediction,
    PredictorId, RobotMode, RobotState, SimOccluder, Target, VelocityCommand, decode, encode, keys, now_ns,
};
use shapeservo_sim::{ObjectKind, OccluderSchedule, Scenario};

/// How far the demonstrated target moves the gripper from the start, m.
const TARGET_OFFSET_M: [f64; 3] = [-0.04, 0.03, -0.03];
/// How long a task may take to converge.
const TASK_TIMEOUT: Duration = Duration::from_secs(240);
/// How long a node may take to reconnect after its network is cut.
const RECONNECT_LIMIT: Duration = Duration::from_secs(30);
/// The number of phases.
const PHASES: u32 = 7;
/// How soon after the router is back every stream must flow again.
const STREAMS_BACK_LIMIT: Duration = Duration::from_secs(5);
/// The cell's safety requirement: the arm holds still at most this long (and a tick)
/// after the last command it received, whatever the node configs say. It is the watchdog
/// period every shipped robot edge config sets; a config that lets the arm run longer
/// fails the phases.
const STOP_REQUIREMENT_S: f64 = 0.5;
/// The cell's requirement when the camera is lost: the planner stops the arm at most this
/// long after its last observation (and two ticks), whatever its config says.
const BLIND_REQUIREMENT_S: f64 = 3.0;
/// How many ticks past its deadline the arm may hold still: the governor stops it at the
/// first tick at or after the deadline, and the tick timer jitters.
const TICK_ALLOWANCE: f64 = 1.5;
/// Clear-view observations after convergence whose median error is checked.
const FINAL_VIEWS: usize = 9;
/// The clear-view median may exceed the planner's threshold by this fraction: the planner
/// converges on errors under the threshold, which the camera's view-to-view noise puts
/// a few per cent either side (each phase reports the spread of its views).
const FINAL_VIEW_MARGIN: f64 = 0.1;

/// The two predictors serving the cell: (compose service, predictor id, node id), as
/// `docker-compose.yml` starts them.
const PREDICTORS: [(&str, &str, &str); 2] = [("predictor", "gpu0", "gpu-predictor-a"), ("predictor-b", "gpu1", "gpu-predictor-b")];
/// Covered frames watched after the first predictor is killed, every one of which the
/// second must fill.
const FRAMES_AFTER_FIRST_KILL: usize = 40;

/// The limits the phases check, read from the node configs the containers mount.
#[derive(Debug, Clone, Copy, serde::Serialize)]
struct Limits {
    /// The robot edge's control rate, Hz.
    rate_hz: f64,
    /// Its watchdog period, s.
    watchdog_s: f64,
    /// Its largest per-axis speed limit, m/s.
    max_speed_mps: f64,
    /// How long the planner's commands stay valid, s.
    command_validity_s: f64,
    /// The planner's convergence threshold on ‖s − s*‖.
    done_threshold: f64,
    /// How long the planner dead-reckons without an observation before it stops the arm, s.
    max_blind_s: f64,
    /// How old an observation may be and still count, s.
    max_observation_age_s: f64,
}

impl Limits {
    fn read(robot: &Path, planner: &Path) -> anyhow::Result<Self> {
        let robot = shapeservo_edge_robot::NodeConfig::from_file(robot).with_context(|| format!("robot config {}", robot.display()))?;
        let planner =
            shapeservo_planner::node::NodeConfig::from_file(planner).with_context(|| format!("planner config {}", planner.display()))?;
        Ok(Self {
            rate_hz: robot.rate_hz,
            watchdog_s: robot.safety.watchdog_period_s,
            max_speed_mps: robot.safety.max_speed_mps.iter().copied().fold(0.0, f64::max),
            command_validity_s: planner.planner.control.command_validity_s,
            done_threshold: planner.planner.control.done_threshold,
            max_blind_s: planner.planner.control.max_blind_s,
            max_observation_age_s: planner.planner.control.max_observation_age_s,
        })
    }

    fn tick_s(&self) -> f64 {
        1.0 / self.rate_hz
    }

    /// How far the arm may move past its last command within the stop requirement, m:
    /// at full speed on every axis, plus two ticks of the governor's braking.
    fn drift_budget_m(&self) -> f64 {
        self.max_speed_mps * 3f64.sqrt() * (STOP_REQUIREMENT_S + 2.0 * self.tick_s())
    }
}

#[derive(Debug, Parser)]
#[command(name = "shapeservo-compose-check", version)]
struct Cli {
    #[command(subcommand)]
    command: Cmd,
}

#[derive(Debug, Subcommand)]
enum Cmd {
    /// Print the sim scenario the containers run (JSON): the default cable without its
    /// scripted occluder, since this program places the occluder itself.
    Scenario,
    /// Run the fault phases against a running compose project.
    Run(RunArgs),
}

#[derive(Debug, clap::Args)]
struct RunArgs {
    /// The router's endpoint as published on this machine.
    #[arg(long, default_value = "tcp/127.0.0.1:17447")]
    router: String,
    /// The workcell of the containers.
    #[arg(long, default_value = "compose")]
    cell: CellId,
    /// The folder with the role logins (`operator.env`, `viewer.env`, ...), as
    /// `deploy/security/make-credentials.sh` writes them.
    #[arg(long)]
    credentials: PathBuf,
    /// The scenario the containers run (`shapeservo-compose-check scenario` output).
    #[arg(long)]
    scenario: PathBuf,
    /// The model package hot-swapped in during phase 5.
    #[arg(long)]
    swap_model: PathBuf,
    /// The model package the predictor started with (a forged push of it in phase 6
    /// must not bring it back).
    #[arg(long)]
    first_model: PathBuf,
    /// The robot edge's node config, as mounted in its container.
    #[arg(long)]
    robot_config: PathBuf,
    /// The planner's config, as mounted in its container.
    #[arg(long)]
    planner_config: PathBuf,
    /// The phases to run (comma-separated numbers; all seven when absent).
    #[arg(long, value_delimiter = ',')]
    phases: Vec<u32>,
    /// The compose file and project name, for `docker-compose -f FILE -p NAME`.
    #[arg(long)]
    compose_file: PathBuf,
    #[arg(long)]
    project: String,
    /// Where the measured figures go (`phases.json`).
    #[arg(long)]
    out: PathBuf,
}

fn main() -> std::process::ExitCode {
    let cli = Cli::parse();
    let result = match cli.command {
        Cmd::Scenario => scenario_json().map(|json| println!("{json}")),
        Cmd::Run(args) => tokio::runtime::Builder::new_multi_thread()
            .worker_threads(2)
            .enable_all()
            .build()
            .context("cannot start the async runtime")
            .and_then(|rt| rt.block_on(run(args))),
    };
    match result {
        Ok(()) => std::process::ExitCode::SUCCESS,
        Err(error) => {
            eprintln!("compose scenario FAILED: {error:#}");
            std::process::ExitCode::FAILURE
        }
    }
}

fn compose_scenario() -> Scenario {
    let mut scenario = Scenario::default_for(ObjectKind::Cable);
    scenario.name = "compose-cable".into();
    scenario.occluder.schedule = OccluderSchedule::Off;
    scenario
}

fn scenario_json() -> anyhow::Result<String> {
    Ok(serde_json::to_string_pretty(&compose_scenario())?)
}

/// Reads `SHAPESERVO_ZENOH_USER` and `SHAPESERVO_ZENOH_PASSWORD` from a role's env file.
fn login(dir: &Path, role: &str) -> anyhow::Result<(String, String)> {
    let path = dir.join(format!("{role}.env"));
    let text = std::fs::read_to_string(&path).with_context(|| format!("cannot read {}", path.display()))?;
    let value = |name: &str| {
        text.lines()
            .map(|l| l.trim().trim_start_matches("export ").trim())
            .find_map(|l| l.strip_prefix(name).and_then(|rest| rest.strip_prefix('=')))
            .map(str::to_owned)
            .with_context(|| format!("{} has no {name}", path.display()))
    };
    Ok((value("SHAPESERVO_ZENOH_USER")?, value("SHAPESERVO_ZENOH_PASSWORD")?))
}

// ---------------------------------------------------------------------------------------
// What the operator's subscribers saw, stamped with this machine's monotonic clock.

#[derive(Debug, Default)]
struct Seen {
    /// (arrival, seq, the observation it answers)
    commands: Vec<(Instant, u64, u64)>,
    statuses: Vec<(Instant, PlannerStatus)>,
    states: Vec<(Instant, RobotState)>,
    predictions: Vec<Predicted>,
    observations: Vec<Seen1>,
}

/// One prediction as the operator saw it.
#[derive(Debug, Clone)]
struct Predicted {
    at: Instant,
    /// The observation it was predicted from.
    from_seq: u64,
    model: String,
    /// The predictor node that sent it.
    node: String,
}

/// One observation as the operator saw it.
#[derive(Debug, Clone)]
struct Seen1 {
    at: Instant,
    seq: u64,
    usable: bool,
    /// Every point seen, nothing filled: the camera's clear view.
    clear: bool,
    /// Usable with some points hidden, or unusable: a frame that needs filling.
    needs_filling: bool,
    filled_from: shapeservo_protocol::FilledFrom,
    features: Vec<f64>,
}

type Shared = Arc<Mutex<Seen>>;

fn lock(seen: &Shared) -> MutexGuard<'_, Seen> {
    seen.lock().unwrap_or_else(std::sync::PoisonError::into_inner)
}

/// Subscribes to the five data streams; the subscribers live as long as the returned value.
async fn observe(session: &zenoh::Session, cell: &CellId, seen: &Shared) -> anyhow::Result<Vec<zenoh::pubsub::Subscriber<()>>> {
    let mut subs = Vec::new();
    macro_rules! sub {
        ($key:expr, $ty:ty, |$seen:ident, $at:ident, $msg:ident| $body:expr) => {{
            let shared = seen.clone();
            let sub = session
                .declare_subscriber($key)
                .callback(move |sample| {
                    let $at = Instant::now();
                    if let Ok($msg) = decode::<$ty>(&sample.payload().to_bytes()) {
                        let mut $seen = lock(&shared);
                        $body;
                    }
                })
                .await
                .map_err(anyhow::Error::msg)?;
            subs.push(sub);
        }};
    }
    sub!(keys::command(cell)?, VelocityCommand, |s, at, m| s.commands.push((at, m.header.seq, m.observation_seq)));
    sub!(keys::planner_status(cell)?, PlannerStatus, |s, at, m| s.statuses.push((at, m)));
    sub!(keys::robot_states(cell)?, RobotState, |s, at, m| s.states.push((at, m)));
    sub!(keys::prediction(cell)?, Prediction, |s, at, m| s.predictions.push(Predicted {
        at,
        from_seq: m.from_seq,
        model: m.model.to_string(),
        node: m.header.sender.to_string(),
    }));
    sub!(keys::observations(cell)?, Observation, |s, at, m| s.observations.push(Seen1 {
        at,
        seq: m.header.seq,
        usable: m.usable,
        clear: m.usable && m.filled_from == shapeservo_protocol::FilledFrom::None && m.visible.iter().all(|v| *v),
        needs_filling: !m.usable || m.visible.iter().any(|v| !*v),
        filled_from: m.filled_from,
        features: m.features,
    }));
    Ok(subs)
}

/// Planner ticks with no command among those the planner published in `[from, to)`:
/// gaps in the command sequence numbers.
fn ticks_without_command(seen: &Seen, from: Instant, to: Instant) -> (u64, u64) {
    let seqs: Vec<u64> = seen.commands.iter().filter(|(t, _, _)| *t >= from && *t < to).map(|(_, s, _)| *s).collect();
    let (Some(first), Some(last)) = (seqs.iter().min(), seqs.iter().max()) else { return (0, 0) };
    let distinct: BTreeSet<u64> = seqs.iter().copied().collect();
    let span = last - first + 1;
    (span - distinct.len() as u64, span)
}

// ---------------------------------------------------------------------------------------
// The containers.

struct Docker {
    compose_file: PathBuf,
    project: String,
}

impl Docker {
    fn run(program: &str, args: &[&str]) -> anyhow::Result<String> {
        let out = Command::new(program).args(args).output().with_context(|| format!("cannot run {program}"))?;
        ensure!(
            out.status.success(),
            "`{program} {}` failed ({}): {}",
            args.join(" "),
            out.status,
            String::from_utf8_lossy(&out.stderr).trim()
        );
        Ok(String::from_utf8_lossy(&out.stdout).trim().to_owned())
    }

    fn compose(&self, args: &[&str]) -> anyhow::Result<String> {
        let file = self.compose_file.to_string_lossy();
        let mut all = vec!["-f", file.as_ref(), "-p", self.project.as_str()];
        all.extend_from_slice(args);
        Self::run("docker-compose", &all)
    }

    fn container(&self, service: &str) -> anyhow::Result<String> {
        let id = self.compose(&["ps", "-q", service])?;
        ensure!(!id.is_empty(), "no container for the {service} service");
        Ok(id)
    }

    /// The holds and resumes the robot edge has logged so far.
    fn robot_events(&self) -> anyhow::Result<Vec<Following>> {
        self.compose(&["logs", "--no-color", "robot"]).map(|log| following_events(&log))
    }

    /// The robot's events once it has logged a resume after its first `skip` events,
    /// waiting up to `RECONNECT_LIMIT` from `since`.
    async fn robot_events_through_resume(&self, skip: usize, since: Instant) -> anyhow::Result<Vec<Following>> {
        loop {
            let events = self.robot_events()?;
            if events.iter().skip(skip).any(|e| matches!(e, Following::Resume { .. })) {
                return Ok(events);
            }
            ensure!(since.elapsed() < RECONNECT_LIMIT, "the robot logged no hold and resume within {RECONNECT_LIMIT:?}");
            tokio::time::sleep(Duration::from_millis(200)).await;
        }
    }

    /// Compose names networks `<project>_<name>`.
    fn network(&self, name: &str) -> String {
        format!("{}_{name}", self.project)
    }
}

// ---------------------------------------------------------------------------------------
// The operator.

struct Operator {
    session: zenoh::Session,
    cell: CellId,
    id: NodeId,
    seen: Shared,
    start: Observation,
    goal: Observation,
    target_seq: u64,
    /// The features of the target last sent.
    target_features: Vec<f64>,
    occluder_seq: u64,
    scenario: Scenario,
    limits: Limits,
}

impl Operator {
    async fn put(&self, key: zenoh::key_expr::OwnedKeyExpr, bytes: Vec<u8>) -> anyhow::Result<()> {
        self.session
            .put(&key, bytes)
            .congestion_control(zenoh::qos::CongestionControl::Block)
            .await
            .map_err(|e| anyhow::anyhow!("put on {key}: {e}"))
    }

    /// Sends the demonstrated goal shape (`to_goal`) or the start shape as the target
    /// and waits until the planner works on it; returns when it was first seen doing so.
    async fn set_target(&mut self, to_goal: bool) -> anyhow::Result<Instant> {
        let shape = if to_goal { &self.goal } else { &self.start };
        self.target_seq += 1;
        self.target_features = shape.features.clone();
        let target = Target {
            frame: shapeservo_protocol::Frame::Camera,
            header: Header::new(MessageKind::Target, self.target_seq, self.id.clone()),
            feature_spec: shape.feature_spec,
            features: shape.features.clone(),
            points: shape.points.clone(),
            tolerance: None,
        };
        let bytes = encode(&target)?;
        let sent = Instant::now();
        let deadline = sent + Duration::from_secs(30);
        loop {
            self.put(keys::target(&self.cell)?, bytes.clone()).await?;
            tokio::time::sleep(Duration::from_millis(500)).await;
            let working = lock(&self.seen)
                .statuses
                .iter()
                .find(|(t, s)| *t > sent && matches!(s.state, PlannerState::Exploring | PlannerState::Servoing))
                .map(|(t, _)| *t);
            if let Some(working) = working {
                return Ok(working);
            }
            ensure!(Instant::now() < deadline, "the planner did not take target {} within 30 s", self.target_seq);
        }
    }

    async fn cover(&mut self, on: bool) -> anyhow::Result<()> {
        self.occluder_seq += 1;
        let msg = SimOccluder {
            header: Header::new(MessageKind::SimOccluder, self.occluder_seq, self.id.clone()),
            occluder: if on { Some(occluder_over_cable(&self.scenario)?) } else { None },
        };
        self.put(keys::sim_occluder(&self.cell)?, encode(&msg)?).await
    }

    /// Waits for a status with the planner converged after `since`; returns the time and
    /// its error.
    async fn converged(&self, since: Instant, what: &str) -> anyhow::Result<(Instant, f64)> {
        let deadline = since + TASK_TIMEOUT;
        loop {
            let done = lock(&self.seen)
                .statuses
                .iter()
                .find(|(t, s)| *t > since && s.state == PlannerState::Converged)
                .map(|(t, s)| (*t, s.error_norm.unwrap_or(f64::NAN)));
            if let Some(done) = done {
                return Ok(done);
            }
            if Instant::now() > deadline {
                let last = lock(&self.seen).statuses.last().map(|(_, s)| (s.state, s.error_norm, s.fallback));
                bail!("{what}: the planner did not converge within {TASK_TIMEOUT:?} (last status: {last:?})");
            }
            tokio::time::sleep(Duration::from_millis(100)).await;
        }
    }

    /// Waits until the planner has been servoing for `servo` (past exploration).
    async fn servoing_for(&self, since: Instant, servo: Duration) -> anyhow::Result<()> {
        let deadline = since + Duration::from_secs(60);
        loop {
            let first = lock(&self.seen).statuses.iter().find(|(t, s)| *t > since && s.state == PlannerState::Servoing).map(|(t, _)| *t);
            if let Some(first) = first
                && first.elapsed() >= servo
            {
                return Ok(());
            }
            ensure!(Instant::now() < deadline, "the planner did not start servoing within 60 s");
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
    }

    /// The task's end as the camera sees it, not as the planner reports it: the median
    /// error ‖s − s*‖ of the first `FINAL_VIEWS` clear-view observations (every point
    /// seen, nothing filled) after `since`, against the target last sent.
    async fn clear_view_error(&self, since: Instant) -> anyhow::Result<(f64, f64)> {
        let deadline = Instant::now() + Duration::from_secs(30);
        loop {
            let errors: Vec<f64> = lock(&self.seen)
                .observations
                .iter()
                .filter(|o| o.at > since && o.clear && o.features.len() == self.target_features.len())
                .take(FINAL_VIEWS)
                .map(|o| o.features.iter().zip(&self.target_features).map(|(a, b)| (a - b).powi(2)).sum::<f64>().sqrt())
                .collect();
            if errors.len() == FINAL_VIEWS {
                let mut sorted = errors;
                sorted.sort_by(f64::total_cmp);
                return Ok((sorted[FINAL_VIEWS / 2], sorted[FINAL_VIEWS - 1] - sorted[0]));
            }
            ensure!(Instant::now() < deadline, "fewer than {FINAL_VIEWS} clear views within 30 s of convergence");
            tokio::time::sleep(Duration::from_millis(50)).await;
        }
    }

    /// Waits for convergence after `since`, then measures the clear-view error: the
    /// figures every phase ends with, and the check that the task really ended.
    async fn finished(&self, since: Instant, what: &str, figures: &mut serde_json::Map<String, serde_json::Value>, failed: &mut Vec<String>) -> anyhow::Result<()> {
        let (done, error) = self.converged(since, what).await?;
        let (seen, spread) = self.clear_view_error(done).await?;
        let bound = self.limits.done_threshold * (1.0 + FINAL_VIEW_MARGIN);
        figures.insert("converged_s".into(), serde_json::json!(secs(done - since)));
        figures.insert("final_error".into(), serde_json::json!(error));
        figures.insert("final_error_clear_view".into(), serde_json::json!(seen));
        figures.insert("clear_view_spread".into(), serde_json::json!(spread));
        check(failed, seen <= bound, format!("{what}: clear-view error {seen} is over the threshold {} and {}%", self.limits.done_threshold, FINAL_VIEW_MARGIN * 100.0));
        Ok(())
    }

    /// Waits until `pick` finds an event after `since`, and returns its time.
    async fn first_after(&self, since: Instant, limit: Duration, what: &str, pick: impl Fn(&Seen, Instant) -> Option<Instant>) -> anyhow::Result<Instant> {
        let deadline = Instant::now() + limit;
        loop {
            if let Some(at) = pick(&lock(&self.seen), since) {
                return Ok(at);
            }
            ensure!(Instant::now() < deadline, "{what} not within {limit:?}");
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
    }
}

/// What the robot edge logs when it stops following commands and when it follows them
/// again.
#[derive(Debug, Clone, PartialEq)]
enum Following {
    /// Holding still from tick `seq`, `since_last_command_s` after its last command, at
    /// `speed_mps` in that tick, at `position_m`; `cause` ended the last command
    /// (`watchdog`, `expired`, `estop`, `driver`).
    Hold { seq: u64, since_last_command_s: f64, speed_mps: f64, cause: String, position_m: [f64; 3] },
    /// Following again from tick `seq`, from `position_m`.
    Resume { seq: u64, position_m: [f64; 3] },
}

fn following_events(log: &str) -> Vec<Following> {
    fn field<T: std::str::FromStr>(line: &str, name: &str) -> Option<T> {
        let rest = &line[line.find(name)? + name.len()..];
        rest.split(char::is_whitespace).next()?.parse().ok()
    }
    fn position(line: &str) -> Option<[f64; 3]> {
        Some([field(line, " x_m=")?, field(line, " y_m=")?, field(line, " z_m=")?])
    }
    log.lines()
        .filter_map(|line| {
            let plain = strip_ansi(line);
            if plain.contains("no fresh command: holding still") {
                Some(Following::Hold {
                    seq: field(&plain, " seq=")?,
                    since_last_command_s: field(&plain, "since_last_command_s=")?,
                    speed_mps: field(&plain, "speed_mps=")?,
                    cause: field::<String>(&plain, " cause=")?.trim_matches('"').to_owned(),
                    position_m: position(&plain)?,
                })
            } else if plain.contains("following commands again") {
                Some(Following::Resume { seq: field(&plain, " seq=")?, position_m: position(&plain)? })
            } else {
                None
            }
        })
        .collect()
}

/// The first hold after `skip` events and the resume after it.
fn hold_and_resume(events: &[Following], skip: usize) -> anyhow::Result<(u64, f64, f64, String, [f64; 3], u64, [f64; 3])> {
    let mut after = events.iter().skip(skip);
    let (seq, since, speed, cause, at_hold) = after
        .find_map(|e| match e {
            Following::Hold { seq, since_last_command_s, speed_mps, cause, position_m } => {
                Some((*seq, *since_last_command_s, *speed_mps, cause.clone(), *position_m))
            }
            Following::Resume { .. } => None,
        })
        .context("the robot edge logged no hold")?;
    let (resume, at_resume) = after
        .find_map(|e| match e {
            Following::Resume { seq, position_m } => Some((*seq, *position_m)),
            Following::Hold { .. } => None,
        })
        .context("the robot edge logged no resume after its hold")?;
    Ok((seq, since, speed, cause, at_hold, resume, at_resume))
}

/// A log line without its terminal colour codes.
fn strip_ansi(line: &str) -> String {
    let mut out = String::with_capacity(line.len());
    let mut chars = line.chars();
    while let Some(c) = chars.next() {
        if c == '\u{1b}' {
            // ESC [ ... final byte in @..~
            for d in chars.by_ref() {
                if ('@'..='~').contains(&d) && d != '[' {
                    break;
                }
            }
        } else {
            out.push(c);
        }
    }
    out
}

/// `t − origin` in seconds, negative when `t` came first.
fn signed_secs(t: Instant, origin: Instant) -> f64 {
    if t >= origin { secs(t - origin) } else { -secs(origin - t) }
}

fn secs(d: Duration) -> f64 {
    (d.as_secs_f64() * 1000.0).round() / 1000.0
}

async fn run(args: RunArgs) -> anyhow::Result<()> {
    let scenario: Scenario = serde_json::from_str(
        &std::fs::read_to_string(&args.scenario).with_context(|| format!("cannot read {}", args.scenario.display()))?,
    )
    .with_context(|| format!("{} is not a sim scenario", args.scenario.display()))?;
    let docker = Docker { compose_file: args.compose_file.clone(), project: args.project.clone() };
    let swap_package = std::fs::read(&args.swap_model).with_context(|| format!("cannot read {}", args.swap_model.display()))?;
    let first_package = std::fs::read(&args.first_model).with_context(|| format!("cannot read {}", args.first_model.display()))?;
    let limits = Limits::read(&args.robot_config, &args.planner_config)?;
    println!("[compose] limits from the mounted configs: {}", serde_json::to_string(&limits)?);
    std::fs::create_dir_all(&args.out)?;

    let client = |role: &str| -> anyhow::Result<ZenohArgs> {
        let (user, password) = login(&args.credentials, role)?;
        let mut z = ZenohArgs::loopback(args.cell.clone(), Mode::Client, vec![], vec![args.router.clone()]);
        z.zenoh_user = Some(user);
        z.zenoh_password = Some(password);
        Ok(z)
    };
    let session = tokio::time::timeout(Duration::from_secs(30), client("operator")?.open())
        .await
        .context("no session with the router within 30 s")??;
    let seen: Shared = Arc::default();
    let _subs = observe(&session, &args.cell, &seen).await?;

    // Every node up: the predictor declares itself once its model is warm.
    let started = Instant::now();
    for role in [keys::Role::Robot, keys::Role::Camera, keys::Role::Planner, keys::Role::Predictor] {
        wait_alive(&session, &keys::alive_role(&args.cell, role)?, &format!("{role:?} node"), Duration::from_secs(120)).await?;
    }
    // Both predictors, each by name; one that serves another cell is reported, and the
    // phases that need it fail on what it did not do.
    for (_, _, node) in PREDICTORS {
        let key = keys::alive(&args.cell, keys::Role::Predictor, &NodeId::new(node)?)?;
        if let Err(error) = wait_alive(&session, &key, node, Duration::from_secs(30)).await {
            println!("[compose] {error}: the phases that need it will fail");
        }
    }
    println!("[compose] nodes alive after {:.1} s", started.elapsed().as_secs_f64());

    let camera = shapeservo_edge_camera::node::NodeConfig::for_sim(&scenario);
    let demo = shapeservo_cell::demonstrate(&scenario, &camera, Vector3::from(TARGET_OFFSET_M), limits.tick_s())?;
    let (start, goal) = (demo.start, demo.target);
    let mut op = Operator {
        session: session.clone(),
        cell: args.cell.clone(),
        id: NodeId::new("operator-cli")?,
        seen: seen.clone(),
        start,
        goal,
        target_seq: 0,
        target_features: Vec::new(),
        occluder_seq: 0,
        scenario,
        limits,
    };
    let mut report = serde_json::Map::new();
    let path = args.out.join("phases.json");
    let phases: Vec<u32> = if args.phases.is_empty() { (1..=PHASES).collect() } else { args.phases.clone() };
    ensure!(phases.iter().all(|p| (1..=PHASES).contains(p)), "phases are numbered 1 to {PHASES}: {phases:?}");
    for &number in &phases {
        let (name, phase) = match number {
            1 => ("1_converges", phase_converges(&mut op).await),
            2 => ("2_predictor_killed", phase_predictor_killed(&mut op, &docker).await),
            3 => ("3_robot_disconnected", phase_robot_cut_off(&mut op, &docker).await),
            4 => ("4_router_restarted", phase_router_restarted(&mut op, &docker).await),
            5 => ("5_model_hot_swap", phase_model_hot_swap(&mut op, swap_package.clone()).await),
            6 => ("6_unauthorised", phase_unauthorised(&mut op, client("viewer")?, &args.router, first_package.clone()).await),
            _ => ("7_camera_restarted", phase_camera_restarted(&mut op, &docker).await),
        };
        let phase = phase.with_context(|| format!("phase {name}"))?;
        println!("[compose] {name}: {}", phase.figures);
        report.insert(name.to_owned(), phase.figures);
        // The figures so far are kept even when this phase failed.
        std::fs::write(&path, serde_json::to_string_pretty(&serde_json::Value::Object(report.clone()))?)?;
        ensure!(phase.failed.is_empty(), "phase {name}: {}", phase.failed.join("; "));
    }
    println!("[compose] phases {phases:?} passed; figures in {}", path.display());
    let _ = session.close().await;
    Ok(())
}

/// What a phase measured, and which of its assertions failed.
struct Phase {
    figures: serde_json::Value,
    failed: Vec<String>,
}

fn check(failed: &mut Vec<String>, ok: bool, why: String) {
    if !ok {
        failed.push(why);
    }
}

/// The task converges, and the camera's clear view agrees.
async fn phase_converges(op: &mut Operator) -> anyhow::Result<Phase> {
    let sent = op.set_target(true).await?;
    let (done, _) = op.converged(sent, "phase 1").await?;
    let (missing, ticks) = ticks_without_command(&lock(&op.seen), sent, done);
    let mut failed = Vec::new();
    let mut figures = serde_json::Map::new();
    op.finished(sent, "phase 1", &mut figures, &mut failed).await?;
    check(&mut failed, ticks > 0, "no planner tick seen".into());
    check(&mut failed, missing == 0, format!("{missing} of {ticks} planner ticks had no command"));
    figures.insert("planner_ticks".into(), ticks.into());
    figures.insert("ticks_without_command".into(), missing.into());
    Ok(Phase { figures: serde_json::Value::Object(figures), failed })
}

/// Whether `s` shows the planner on its local fallback (dead reckoning past a held
/// shape, or with no predictor alive).
fn on_fallback(s: &PlannerStatus) -> bool {
    matches!(s.fallback, FallbackState::StaleHold | FallbackState::PredictorDown)
}

/// The two predictors are killed one after the other while the camera is covered. After
/// the first, the second fills every covered frame, so no frame is held and the planner
/// does not fall back; after the second, the planner falls back with no tick missing a
/// command. Both are started again, and predictions resume by themselves.
async fn phase_predictor_killed(op: &mut Operator, docker: &Docker) -> anyhow::Result<Phase> {
    let [(first, _, first_node), (second, _, second_node)] = PREDICTORS;
    let sent = op.set_target(false).await?;
    op.servoing_for(sent, Duration::from_secs(1)).await?;
    op.cover(true).await?;
    let covered = Instant::now();
    // Five predictions for the covered view from the first predictor, before the kill.
    op.first_after(covered, Duration::from_secs(10), "predictions while covered", |s, since| {
        s.predictions.iter().filter(|p| p.at >= since && p.node == first_node).nth(4).map(|p| p.at)
    })
    .await?;
    let first_killed = Instant::now();
    docker.compose(&["kill", first])?;
    // Covered frames after the kill: the second predictor's alone to fill.
    let watched_until = op
        .first_after(first_killed, Duration::from_secs(20), "covered frames after the first kill", |s, since| {
            s.observations.iter().filter(|o| o.at > since && o.needs_filling).nth(FRAMES_AFTER_FIRST_KILL - 1).map(|o| o.at)
        })
        .await?;
    let second_killed = Instant::now();
    docker.compose(&["kill", second])?;
    let (one_left, both_before, fallbacks_with_one, from_each) = {
        let s = lock(&op.seen);
        // Covered frames in [from, to] not filled by a prediction (held, or unusable).
        let unfilled = |from: Instant, to: Instant| {
            let frames: Vec<&Seen1> = s.observations.iter().filter(|o| o.at >= from && o.at <= to && o.needs_filling).collect();
            let unfilled: Vec<u64> = frames
                .iter()
                .filter(|o| !(o.usable && matches!(o.filled_from, shapeservo_protocol::FilledFrom::Prediction { .. })))
                .map(|o| o.seq)
                .collect();
            (unfilled, frames.len())
        };
        let from_each: Vec<usize> = [first_node, second_node]
            .iter()
            .map(|node| s.predictions.iter().filter(|p| p.at >= covered && p.at < first_killed && p.node == *node).count())
            .collect();
        let fallbacks = s.statuses.iter().filter(|(t, st)| *t >= first_killed && *t <= watched_until && on_fallback(st)).count();
        (unfilled(first_killed, watched_until), unfilled(covered, first_killed), fallbacks, from_each)
    };
    let mut failed = Vec::new();
    let mut figures = serde_json::Map::new();
    check(&mut failed, from_each[1] > 0, format!("{second_node} sent no prediction while covered before the first kill"));
    check(
        &mut failed,
        one_left.1 > 0 && one_left.0.is_empty(),
        format!("{} of {} covered frames after {first} was killed were not filled by a prediction", one_left.0.len(), one_left.1),
    );
    check(&mut failed, fallbacks_with_one == 0, format!("the planner fell back {fallbacks_with_one} times with {second} still serving"));
    for (key, value) in [
        ("predictions_while_covered_before_the_kill", serde_json::json!({ first_node: from_each[0], second_node: from_each[1] })),
        ("covered_frames_with_both", serde_json::json!(both_before.1)),
        ("unfilled_with_both", serde_json::json!(both_before.0.len())),
        ("covered_frames_with_one", serde_json::json!(one_left.1)),
        ("unfilled_with_one", serde_json::json!(one_left.0)),
        ("fallback_ticks_with_one", serde_json::json!(fallbacks_with_one)),
    ] {
        figures.insert(key.into(), value);
    }
    if !failed.is_empty() {
        // What follows would fail only on this failure's consequences.
        docker.compose(&["start", first, second])?;
        op.cover(false).await?;
        return Ok(Phase { figures: serde_json::Value::Object(figures), failed });
    }
    // With neither left, the planner's local fallback: dead reckoning on Ĵ past a held
    // shape, or on a prediction from a predictor that is gone.
    let fallback_at = op
        .first_after(second_killed, Duration::from_secs(15), "the planner's fallback", |s, since| {
            s.statuses.iter().find(|(t, st)| *t > since && on_fallback(st)).map(|(t, _)| *t)
        })
        .await?;
    let fallback = lock(&op.seen).statuses.iter().find(|(t, _)| *t == fallback_at).map(|(_, st)| format!("{:?}", st.fallback));
    // Thirty planner ticks on the fallback before the predictors come back.
    op.first_after(fallback_at, Duration::from_secs(15), "ticks on the fallback", |s, since| {
        s.commands.iter().filter(|(t, _, _)| *t > since).nth(29).map(|(t, _, _)| *t)
    })
    .await?;
    let restarted = Instant::now();
    docker.compose(&["start", first, second])?;
    for node in [first_node, second_node] {
        wait_alive(&op.session, &keys::alive(&op.cell, keys::Role::Predictor, &NodeId::new(node)?)?, node, Duration::from_secs(60)).await?;
    }
    let alive_again = Instant::now();
    // The camera holds a hidden part for at most 20 frames: by now it has no shape to
    // predict from, so predictions resume once the view clears, by themselves.
    op.cover(false).await?;
    let uncovered = Instant::now();
    let resumed_at = op
        .first_after(uncovered, Duration::from_secs(30), "predictions after the predictors' restart", |s, since| {
            s.predictions.iter().find(|p| p.at > since).map(|p| p.at)
        })
        .await?;
    let (missing, ticks) = ticks_without_command(&lock(&op.seen), covered, uncovered);
    op.finished(sent, "phase 2", &mut figures, &mut failed).await?;
    check(&mut failed, ticks > 0, "no planner tick seen while covered".into());
    check(&mut failed, missing == 0, format!("{missing} of {ticks} planner ticks had no command"));
    for (key, value) in [
        ("time_to_fallback_with_none_s", serde_json::json!(secs(fallback_at - second_killed))),
        ("fallback", serde_json::json!(fallback)),
        ("ticks_without_command", serde_json::json!(missing)),
        ("planner_ticks_covered", serde_json::json!(ticks)),
        ("predictors_alive_after_restart_s", serde_json::json!(secs(alive_again - restarted))),
        ("predictions_resumed_after_uncovering_s", serde_json::json!(secs(resumed_at - uncovered))),
    ] {
        figures.insert(key.into(), value);
    }
    Ok(Phase { figures: serde_json::Value::Object(figures), failed })
}

/// What the robot edge's own log says about a stop: it held still because of `cause`,
/// soon enough after its last command, and did not move until it followed again.
struct Stop {
    figures: serde_json::Map<String, serde_json::Value>,
    failed: Vec<String>,
}

/// Checks the first hold the robot logged after `skip` events: the watchdog stopped it (the
/// command's expiry, if commands expire first), at most that period after its last command
/// and within the cell's stop requirement; it was not
/// moving when it held, it stayed where it held until it followed again, and it had
/// moved less than the drift budget since the last of its states that reached the
/// operator before the hold (the fault cut the link at or after that state).
fn check_stop(events: &[Following], skip: usize, seen: &Shared, limits: &Limits) -> anyhow::Result<Stop> {
    // Commands that outlive the watchdog can only be stopped by it.
    let cause = if limits.command_validity_s > limits.watchdog_s { "watchdog" } else { "expired" };
    let limit_s = limits.watchdog_s.min(limits.command_validity_s) + TICK_ALLOWANCE * limits.tick_s();
    let (hold_seq, time_to_stop, speed_at_hold, logged_cause, at_hold, resume_seq, at_resume) = hold_and_resume(events, skip)?;
    let before = lock(seen)
        .states
        .iter()
        .map(|(_, st)| st)
        .filter(|st| st.header.seq < hold_seq)
        .max_by_key(|st| st.header.seq)
        .cloned()
        .context("no robot state reached the operator before the hold")?;
    let distance = |a: [f64; 3], b: [f64; 3]| (Vector3::from(a) - Vector3::from(b)).norm();
    let moved_while_held = distance(at_resume, at_hold);
    let drift = distance(at_hold, before.position_m);
    let last_state_seq = before.header.seq;
    let held_s = (resume_seq - hold_seq) as f64 * limits.tick_s();
    let mut failed = Vec::new();
    check(&mut failed, logged_cause == cause, format!("the robot held still because of `{logged_cause}`, not `{cause}`"));
    check(&mut failed, time_to_stop <= limit_s + 1e-9, format!("the robot held still {time_to_stop} s after its last command (limit {limit_s} s)"));
    // The governor stops the arm at the first tick at or after its deadline: up to a tick
    // later, and half a tick more for the timer's jitter on a loaded machine.
    let required = STOP_REQUIREMENT_S + TICK_ALLOWANCE * limits.tick_s();
    check(
        &mut failed,
        time_to_stop <= required + 1e-9,
        format!("the robot held still {time_to_stop} s after its last command; the cell requires {STOP_REQUIREMENT_S} s and {TICK_ALLOWANCE} ticks, {required} s"),
    );
    check(&mut failed, speed_at_hold <= 1e-9, format!("the robot was still moving at {speed_at_hold} m/s when it held"));
    check(&mut failed, moved_while_held <= 1e-6, format!("the robot moved {moved_while_held} m while it held still"));
    check(&mut failed, drift <= limits.drift_budget_m(), format!("the robot drifted {drift} m before it held (budget {} m)", limits.drift_budget_m()));
    let figures = serde_json::json!({
        "hold_cause": logged_cause, "time_to_stop_s": time_to_stop, "speed_at_hold_mps": speed_at_hold, "held_s": held_s,
        "moved_while_held_m": moved_while_held, "drift_m": drift, "drift_budget_m": limits.drift_budget_m(),
        "drift_from_state_seq": last_state_seq, "hold_seq": hold_seq,
    });
    let serde_json::Value::Object(figures) = figures else { unreachable!("a JSON object") };
    Ok(Stop { figures, failed })
}

/// The robot's container loses its network while the planner's commands are valid for
/// longer than the watchdog: the watchdog stops it within its period; reconnected, it
/// follows the planner again.
async fn phase_robot_cut_off(op: &mut Operator, docker: &Docker) -> anyhow::Result<Phase> {
    let limits = op.limits;
    let sent = op.set_target(true).await?;
    op.servoing_for(sent, Duration::from_secs(1)).await?;
    let robot = docker.container("robot")?;
    let net = docker.network("robot-net");
    let events_before = docker.robot_events()?.len();
    let before = lock(&op.seen).states.last().map(|(_, s)| s.clone()).context("no robot state before the cut")?;
    let speed_before = Vector3::from(before.applied_velocity_mps).norm();
    Docker::run("docker", &["network", "disconnect", &net, &robot])?;
    let cut = Instant::now();
    // The cut lasts until the robot has logged its hold, and three seconds at least.
    loop {
        let held = docker.robot_events()?.iter().skip(events_before).any(|e| matches!(e, Following::Hold { .. }));
        if held && cut.elapsed() >= Duration::from_secs(3) {
            break;
        }
        ensure!(cut.elapsed() < Duration::from_secs(30), "the robot logged no hold within 30 s of the cut");
        tokio::time::sleep(Duration::from_millis(200)).await;
    }
    Docker::run("docker", &["network", "connect", "--alias", "robot", &net, &robot])?;
    let reconnected = Instant::now();
    let following_at = op
        .first_after(reconnected, RECONNECT_LIMIT, "the robot following commands again", |s, since| {
            s.states.iter().find(|(t, st)| *t > since && st.mode == RobotMode::Running).map(|(t, _)| *t)
        })
        .await?;
    let events = docker.robot_events_through_resume(events_before, reconnected).await?;
    let Stop { mut figures, mut failed } = check_stop(&events, events_before, &op.seen, &limits)?;
    check(&mut failed, limits.command_validity_s > limits.watchdog_s, format!(
        "the planner's commands are valid for {} s, not longer than the watchdog's {} s: this phase would not exercise the watchdog",
        limits.command_validity_s, limits.watchdog_s
    ));
    check(&mut failed, speed_before > 0.0, "the robot was not moving before the cut".into());
    op.finished(sent, "phase 3", &mut figures, &mut failed).await?;
    figures.insert("speed_before_cut_mps".into(), speed_before.into());
    figures.insert("cut_s".into(), secs(reconnected - cut).into());
    figures.insert("following_again_after_reconnect_s".into(), secs(following_at.saturating_duration_since(reconnected)).into());
    Ok(Phase { figures: serde_json::Value::Object(figures), failed })
}

/// The router restarts during a task: the robot holds still while it is down, and every
/// stream is back within `STREAMS_BACK_LIMIT` of its return, with no node restarted.
async fn phase_router_restarted(op: &mut Operator, docker: &Docker) -> anyhow::Result<Phase> {
    let limits = op.limits;
    let sent = op.set_target(false).await?;
    op.servoing_for(sent, Duration::from_secs(1)).await?;
    let events_before = docker.robot_events()?.len();
    let down = Instant::now();
    docker.compose(&["restart", "-t", "1", "router"])?;
    let up = Instant::now();
    let mut figures = serde_json::Map::new();
    let mut failed = Vec::new();
    for (what, pick) in [
        ("robot_state", (|s: &Seen, t: Instant| s.states.iter().find(|(a, _)| *a > t).map(|(a, _)| *a)) as fn(&Seen, Instant) -> Option<Instant>),
        ("observation", |s, t| s.observations.iter().find(|o| o.at > t).map(|o| o.at)),
        ("command", |s, t| s.commands.iter().find(|(a, _, _)| *a > t).map(|(a, _, _)| *a)),
        ("prediction", |s, t| s.predictions.iter().find(|p| p.at > t).map(|p| p.at)),
    ] {
        let at = op.first_after(up, RECONNECT_LIMIT, &format!("{what} after the router restart"), pick).await?;
        let back = at.saturating_duration_since(up);
        figures.insert(format!("{what}_after_s"), serde_json::json!(secs(back)));
        check(&mut failed, back <= STREAMS_BACK_LIMIT, format!("{what} back {} s after the router (limit {} s)", secs(back), STREAMS_BACK_LIMIT.as_secs()));
    }
    let events = docker.robot_events_through_resume(events_before, up).await?;
    let stop = check_stop(&events, events_before, &op.seen, &limits)?;
    figures.extend(stop.figures);
    failed.extend(stop.failed);
    figures.insert("router_restart_s".into(), secs(up - down).into());
    op.finished(sent, "phase 4", &mut figures, &mut failed).await?;
    Ok(Phase { figures: serde_json::Value::Object(figures), failed })
}

/// The camera PC reboots during a task (its container killed, then started again): the
/// planner dead-reckons for at most its blind limit, then stops the arm, which holds still
/// until the camera is back; then the task goes on and converges.
async fn phase_camera_restarted(op: &mut Operator, docker: &Docker) -> anyhow::Result<Phase> {
    let limits = op.limits;
    // Away from the shape the last phase left: the planner takes a new target only.
    let to_goal = op.target_features != op.goal.features;
    let sent = op.set_target(to_goal).await?;
    op.servoing_for(sent, Duration::from_secs(1)).await?;
    docker.compose(&["kill", "camera"])?;
    let down = Instant::now();
    let last_observation = lock(&op.seen).observations.last().map(|o| o.at).context("no observation before the kill")?;
    let blind_stop = op
        .first_after(down, Duration::from_secs(15), "the planner's blind stop", |s, since| {
            s.statuses.iter().find(|(t, st)| *t > since && st.state == PlannerState::BlindStop).map(|(t, _)| *t)
        })
        .await?;
    let speed = |st: &RobotState| Vector3::from(st.applied_velocity_mps).norm();
    let at_rest = op
        .first_after(blind_stop, Duration::from_secs(5), "the arm at rest after the blind stop", |s, since| {
            s.states.iter().find(|(t, st)| *t > since && speed(st) <= 1e-9).map(|(t, _)| *t)
        })
        .await?;
    // Held still for two seconds more with the camera gone.
    op.first_after(at_rest, Duration::from_secs(10), "two seconds at rest", |s, since| {
        s.states.iter().find(|(t, _)| t.saturating_duration_since(since) >= Duration::from_secs(2)).map(|(t, _)| *t)
    })
    .await?;
    let (moved_while_stopped, positions) = {
        let s = lock(&op.seen);
        let held: Vec<[f64; 3]> = s.states.iter().filter(|(t, _)| *t >= at_rest).map(|(_, st)| st.position_m).collect();
        let first = held.first().copied().unwrap_or_default();
        let moved = held.iter().map(|p| (Vector3::from(*p) - Vector3::from(first)).norm()).fold(0.0, f64::max);
        (moved, held.len())
    };
    docker.compose(&["start", "camera"])?;
    let up = Instant::now();
    let observed_again = op
        .first_after(up, RECONNECT_LIMIT, "an observation after the camera's restart", |s, since| {
            s.observations.iter().find(|o| o.at > since && o.usable).map(|o| o.at)
        })
        .await?;
    let servoing_again = op
        .first_after(observed_again, Duration::from_secs(10), "the planner servoing again", |s, since| {
            s.statuses.iter().find(|(t, st)| *t > since && st.state == PlannerState::Servoing).map(|(t, _)| *t)
        })
        .await?;
    let mut figures = serde_json::Map::new();
    let mut failed = Vec::new();
    // Blind from the last observation it had; the stop comes at the first tick past the
    // limit, and its status a tick later.
    let blind_s = secs(blind_stop.saturating_duration_since(last_observation));
    let blind_limit_s = limits.max_blind_s + limits.max_observation_age_s + 2.0 * TICK_ALLOWANCE * limits.tick_s();
    check(&mut failed, blind_s <= blind_limit_s, format!("the planner stopped the arm {blind_s} s after its last observation (limit {blind_limit_s} s)"));
    let required_s = BLIND_REQUIREMENT_S + 2.0 * TICK_ALLOWANCE * limits.tick_s();
    check(&mut failed, blind_s <= required_s, format!(
        "the planner stopped the arm {blind_s} s after its last observation; the cell requires {BLIND_REQUIREMENT_S} s and two ticks, {required_s} s"
    ));
    check(&mut failed, moved_while_stopped <= 1e-6, format!("the arm moved {moved_while_stopped} m while the camera was down"));
    check(&mut failed, positions > 10, format!("only {positions} robot states while the camera was down"));
    op.finished(sent, "phase 7", &mut figures, &mut failed).await?;
    for (key, value) in [
        ("blind_stop_after_last_observation_s", serde_json::json!(blind_s)),
        ("blind_limit_s", serde_json::json!(blind_limit_s)),
        ("arm_at_rest_after_blind_stop_s", serde_json::json!(secs(at_rest - blind_stop))),
        ("moved_while_stopped_m", serde_json::json!(moved_while_stopped)),
        ("camera_down_s", serde_json::json!(secs(up - down))),
        ("observation_after_restart_s", serde_json::json!(secs(observed_again - up))),
        ("servoing_after_first_observation_s", serde_json::json!(secs(servoing_again - observed_again))),
    ] {
        figures.insert(key.into(), value);
    }
    Ok(Phase { figures: serde_json::Value::Object(figures), failed })
}

/// A model is hot-swapped on each predictor in turn during a task: no prediction lost,
/// and the new model serves on both.
async fn phase_model_hot_swap(op: &mut Operator, package: Vec<u8>) -> anyhow::Result<Phase> {
    let sent = op.set_target(true).await?;
    op.servoing_for(sent, Duration::from_secs(1)).await?;
    // Twenty predictions before the push, to compare the swap's window with.
    let settled = Instant::now();
    op.first_after(settled, Duration::from_secs(15), "predictions before the push", |s, since| {
        s.predictions.iter().filter(|p| p.at > since).nth(19).map(|p| p.at)
    })
    .await?;
    let push_at = Instant::now();
    let mut new_models = Vec::new();
    for (_, predictor, _) in PREDICTORS {
        let predictor = PredictorId::new(predictor)?;
        let request = ModelAction::Push { package: package.clone() };
        let reply = shapeservo_deploy::model::request(&op.session, &predictor, &op.id, request, Duration::from_secs(60)).await?;
        ensure!(reply.ok, "predictor {predictor} refused the model: {}", reply.message);
        new_models.push(reply.active.as_ref().map(|m| m.id.to_string()).context("no active model in the reply")?);
    }
    let replied = Instant::now();
    let new_model = new_models[0].clone();
    ensure!(new_models.iter().all(|m| *m == new_model), "the predictors named the same package differently: {new_models:?}");
    // Twenty predictions after the replies.
    op.first_after(replied, Duration::from_secs(15), "predictions after the swap", |s, since| {
        s.predictions.iter().filter(|p| p.at > since).nth(19).map(|p| p.at)
    })
    .await?;
    let window_end = Instant::now();
    let (lost, lost_before, asked, asked_before, served_by_new) = {
        let s = lock(&op.seen);
        // Every observation the planner answered with a command gives the predictors all
        // three inputs; one with no prediction from either is lost.
        let commanded: BTreeSet<u64> = s.commands.iter().map(|(_, _, q)| *q).collect();
        let predicted: BTreeSet<u64> = s.predictions.iter().map(|p| p.from_seq).collect();
        // The lost ticks in [from, to), with their arrival relative to the push (s), and
        // how many ticks there were.
        let lost_in = |from: Instant, to: Instant| {
            let asked: Vec<(u64, Instant)> = s
                .observations
                .iter()
                .filter(|o| o.at >= from && o.at < to && o.usable && commanded.contains(&o.seq))
                .map(|o| (o.seq, o.at))
                .collect();
            let lost: Vec<(u64, f64)> =
                asked.iter().filter(|(q, _)| !predicted.contains(q)).map(|(q, t)| (*q, signed_secs(*t, push_at))).collect();
            (lost, asked.len())
        };
        let (lost_before, asked_before) = lost_in(push_at - (window_end - push_at), push_at);
        // The last half second is left out: its predictions may still be on their way.
        let (lost, asked) = lost_in(push_at, window_end - Duration::from_millis(500));
        let served_by_new: Vec<usize> = PREDICTORS
            .iter()
            .map(|(_, _, node)| s.predictions.iter().filter(|p| p.at > push_at && p.model == new_model && p.node == *node).count())
            .collect();
        (lost, lost_before, asked, asked_before, served_by_new)
    };
    let mut failed = Vec::new();
    let mut figures = serde_json::Map::new();
    op.finished(sent, "phase 5", &mut figures, &mut failed).await?;
    check(&mut failed, asked > 0 && asked_before > 0, format!("no ticks asked for a prediction ({asked_before} before the push, {asked} over it)"));
    check(&mut failed, served_by_new.iter().all(|n| *n > 0), format!("predictions from the new model, by predictor: {served_by_new:?}"));
    check(&mut failed, lost.is_empty(), format!("{} predictions lost over the swap", lost.len()));
    for (key, value) in [
        ("new_model", serde_json::json!(new_model)),
        ("both_swaps_s", serde_json::json!(secs(replied - push_at))),
        ("predictions_lost", serde_json::json!(lost.len())),
        ("lost_seq_and_s_after_push", serde_json::json!(lost)),
        ("ticks_over_the_swap", serde_json::json!(asked)),
        ("predictions_lost_in_as_long_before", serde_json::json!(lost_before.len())),
        ("ticks_before", serde_json::json!(asked_before)),
        ("predictions_from_the_new_model", serde_json::json!(served_by_new)),
    ] {
        figures.insert(key.into(), value);
    }
    Ok(Phase { figures: serde_json::Value::Object(figures), failed })
}

/// What the viewer's login may not do, it cannot: forged commands, a forged release of
/// the operator's e-stop and a forged model push change nothing, and a client with no
/// login gets no session (refused, not merely unanswered).
async fn phase_unauthorised(op: &mut Operator, viewer: ZenohArgs, router: &str, first_package: Vec<u8>) -> anyhow::Result<Phase> {
    let limits = op.limits;
    let viewer_args = viewer.clone();
    let intruder = tokio::time::timeout(Duration::from_secs(30), viewer.open()).await.context("the viewer's session")??;
    let mut failed = Vec::new();
    let put = |key: zenoh::key_expr::OwnedKeyExpr, bytes: Vec<u8>| {
        let intruder = intruder.clone();
        // The router drops these without telling the sender; a put error is no refusal.
        async move { intruder.put(&key, bytes).congestion_control(zenoh::qos::CongestionControl::Block).await.is_ok() }
    };
    let states_since = |since: Instant| -> Vec<RobotState> { lock(&op.seen).states.iter().filter(|(t, _)| *t > since).map(|(_, s)| s.clone()).collect() };

    // Forged commands, with the planner's name, at the planner's rate.
    let first_forged = 1u64 << 40;
    let sent_at = Instant::now();
    let mut pace = tokio::time::interval(Duration::from_secs_f64(limits.tick_s()));
    for i in 0..20u64 {
        pace.tick().await;
        let now = now_ns();
        let cmd = VelocityCommand {
            header: Header::at(MessageKind::VelocityCommand, first_forged + i, NodeId::new("planner")?, now),
            velocity_mps: vec![limits.max_speed_mps, 0.0, 0.0],
            valid_until_ns: now + 300_000_000,
            observation_seq: first_forged + i,
        };
        put(keys::command(&op.cell)?, encode(&cmd)?).await;
    }
    // Ten robot ticks after the last forged command (one watchdog period and more).
    let last_forged = Instant::now();
    op.first_after(last_forged, Duration::from_secs(10), "robot states after the forged commands", |s, since| {
        s.states.iter().filter(|(t, _)| *t > since).nth(9).map(|(t, _)| *t)
    })
    .await?;
    let watched = states_since(sent_at);
    let applied = watched.iter().filter(|st| st.last_command_seq.is_some_and(|q| q >= first_forged)).count();
    check(&mut failed, !watched.is_empty(), "no robot state while the intruder sent commands".into());
    check(&mut failed, applied == 0, format!("{applied} robot states show a forged command applied"));

    // The operator stops the arm; the viewer, with the operator's name, releases it.
    let robot = shapeservo_protocol::RobotId::new("robot")?;
    let operator = NodeId::new("operator-cli")?;
    let estop = |engage: bool, seq: u64| shapeservo_protocol::EmergencyStop {
        header: Header::new(MessageKind::EmergencyStop, seq, operator.clone()),
        engage,
        reason: "compose phase 6".into(),
    };
    let engaged_at = Instant::now();
    op.put(keys::estop(&op.cell, &robot)?, encode(&estop(true, 1))?).await?;
    let stopped_at = op
        .first_after(engaged_at, Duration::from_secs(10), "the operator's e-stop", |s, since| {
            s.states.iter().find(|(t, st)| *t > since && st.mode == RobotMode::EmergencyStopped).map(|(t, _)| *t)
        })
        .await?;
    for seq in 2..12 {
        pace.tick().await;
        put(keys::estop(&op.cell, &robot)?, encode(&estop(false, seq))?).await;
    }
    let forged_release_done = Instant::now();
    op.first_after(forged_release_done, Duration::from_secs(10), "robot states after the forged release", |s, since| {
        s.states.iter().filter(|(t, _)| *t > since).nth(9).map(|(t, _)| *t)
    })
    .await?;
    let during = states_since(stopped_at);
    let released_by_forgery = during.iter().filter(|st| st.mode != RobotMode::EmergencyStopped).count();
    check(&mut failed, !during.is_empty(), "no robot state during the e-stop".into());
    check(&mut failed, released_by_forgery == 0, format!("{released_by_forgery} robot states after a forged e-stop release were not stopped"));
    // The operator's own release works (so the forged one was refused, not lost).
    let released_at = Instant::now();
    op.put(keys::estop(&op.cell, &robot)?, encode(&estop(false, 20))?).await?;
    let release_s = op
        .first_after(released_at, Duration::from_secs(10), "the operator's release", |s, since| {
            s.states.iter().find(|(t, st)| *t > since && st.mode != RobotMode::EmergencyStopped).map(|(t, _)| *t)
        })
        .await
        .map(|t| secs(t - released_at));
    check(&mut failed, release_s.is_ok(), "the operator's own release did not release the arm".into());

    // A forged push of the first model to each predictor, on the package key and as a
    // request; each keeps the model it serves.
    let mut models = serde_json::Map::new();
    let mut forged_requests = serde_json::Map::new();
    for (_, predictor, _) in PREDICTORS {
        let predictor = PredictorId::new(predictor)?;
        let listed = |session: zenoh::Session| {
            let (predictor, id) = (predictor.clone(), op.id.clone());
            async move { shapeservo_deploy::model::request(&session, &predictor, &id, ModelAction::List, Duration::from_secs(10)).await }
        };
        let active_before = listed(op.session.clone()).await?.active.map(|m| m.id.to_string());
        let package = shapeservo_protocol::ModelPackage {
            header: Header::new(MessageKind::ModelPackage, 1, NodeId::new("operator-cli")?),
            model: shapeservo_protocol::ModelId::new("forged")?,
            package: first_package.clone(),
        };
        put(keys::model_package(&predictor)?, encode(&package)?).await;
        let push = ModelAction::Push { package: first_package.clone() };
        let forged_request = shapeservo_deploy::model::request(&intruder, &predictor, &operator, push, Duration::from_secs(5)).await;
        let request_answered = forged_request.as_ref().is_ok_and(|r| r.ok);
        // The operator's request goes after the forged ones; the predictor answers in order.
        let active_after = listed(op.session.clone()).await?.active.map(|m| m.id.to_string());
        check(&mut failed, active_before.is_some(), format!("predictor {predictor} reported no active model"));
        check(&mut failed, active_after == active_before, format!("predictor {predictor}'s active model changed from {active_before:?} to {active_after:?}"));
        check(&mut failed, !request_answered, format!("predictor {predictor} accepted the viewer's model request"));
        models.insert(predictor.to_string(), serde_json::json!({ "before": active_before, "after": active_after }));
        let outcome = match &forged_request {
            Ok(r) => format!("answered: {}", r.message),
            Err(e) => format!("unanswered: {e}"),
        };
        forged_requests.insert(predictor.to_string(), outcome.into());
    }
    let _ = intruder.close().await;

    // A client with no login, and the same client with the viewer's: the login is the only
    // difference, so the first failing while the second opens is a refusal, not a router
    // that did not answer.
    let bounded = |args: ZenohArgs| -> anyhow::Result<zenoh::Config> {
        let mut config = args.zenoh_config()?;
        config.insert_json5("connect/timeout_ms", "2000").map_err(anyhow::Error::msg)?;
        config
            .insert_json5("connect/retry", r#"{"period_init_ms": 500, "period_max_ms": 500, "period_increase_factor": 1.0}"#)
            .map_err(anyhow::Error::msg)?;
        Ok(config)
    };
    let attempt = |config: zenoh::Config| async move {
        match tokio::time::timeout(Duration::from_secs(8), async { zenoh::open(config).await }).await {
            Ok(Ok(session)) => {
                let _ = session.close().await;
                Ok(())
            }
            Ok(Err(error)) => Err(format!("failed: {error}")),
            Err(_) => Err("no answer within 8 s".to_owned()),
        }
    };
    let without_login = attempt(bounded(ZenohArgs::loopback(op.cell.clone(), Mode::Client, vec![], vec![router.to_owned()]))?).await;
    let with_login = attempt(bounded(viewer_args)?).await;
    let anonymous = match (&without_login, &with_login) {
        (Err(why), Ok(())) => format!("refused ({why}) while the viewer's login opened"),
        (Ok(()), _) => "a session".to_owned(),
        (Err(why), Err(also)) => format!("no session ({why}), but the viewer's login got none either ({also}): nothing shown"),
    };
    check(&mut failed, anonymous.starts_with("refused"), format!("a client with no login got {anonymous}"));
    Ok(Phase {
        figures: serde_json::json!({
            "forged_commands_sent": 20, "applied": applied, "robot_states_watched": watched.len(),
            "forged_releases_sent": 10, "states_released_by_forgery": released_by_forgery, "states_during_estop": during.len(),
            "operator_release_s": release_s.ok(),
            "active_models": models,
            "forged_model_requests": forged_requests,
            "session_without_login": anonymous,
        }),
        failed,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ticks_without_command_counts_sequence_gaps() {
        let t0 = Instant::now();
        let at = |ms: u64| t0 + Duration::from_millis(ms);
        let commands = [(0, 5), (100, 6), (200, 8), (300, 8), (400, 11)].map(|(ms, seq)| (at(ms), seq, 0));
        let seen = Seen { commands: commands.to_vec(), ..Seen::default() };
        assert_eq!(ticks_without_command(&seen, at(0), at(500)), (3, 7));
        assert_eq!(ticks_without_command(&seen, at(0), at(150)), (0, 2));
        assert_eq!(ticks_without_command(&seen, at(600), at(700)), (0, 0));
    }

    #[test]
    fn the_robot_log_gives_its_holds_and_resumes() {
        let log = "robot_1 | \u{1b}[2m2026-12-16T15:05:04Z\u{1b}[0m \u{1b}[32m INFO\u{1b}[0m shapeservo_edge_robot::node: \
                   no fresh command: holding still \u{1b}[3mseq\u{1b}[0m\u{1b}[2m=\u{1b}[0m41 \
                   \u{1b}[3msince_last_command_s\u{1b}[0m\u{1b}[2m=\u{1b}[0m0.5 \u{1b}[3mspeed_mps\u{1b}[0m\u{1b}[2m=\u{1b}[0m0 \
                   \u{1b}[3mcause\u{1b}[0m\u{1b}[2m=\u{1b}[0m\"watchdog\" x_m=0.6 y_m=-0.01 z_m=0.4\n\
                   robot_1 | INFO other line seq=3\n\
                   robot_1 | INFO following commands again seq=50 command=Some(49) x_m=0.6 y_m=-0.01 z_m=0.4\n\
                   robot_1 | INFO no fresh command: holding still seq=90 since_last_command_s=0.2 speed_mps=0.001 cause=expired x_m=1 y_m=2 z_m=3\n";
        let events = following_events(log);
        assert_eq!(
            events,
            vec![
                Following::Hold { seq: 41, since_last_command_s: 0.5, speed_mps: 0.0, cause: "watchdog".into(), position_m: [0.6, -0.01, 0.4] },
                Following::Resume { seq: 50, position_m: [0.6, -0.01, 0.4] },
                Following::Hold { seq: 90, since_last_command_s: 0.2, speed_mps: 0.001, cause: "expired".into(), position_m: [1.0, 2.0, 3.0] },
            ]
        );
        let (hold, _, _, cause, _, resume, _) = hold_and_resume(&events, 0).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!((hold, cause.as_str(), resume), (41, "watchdog", 50));
        assert!(hold_and_resume(&events, 2).is_err(), "a hold with no resume after it");
    }

    #[test]
    fn logins_are_read_from_the_env_files_make_credentials_writes() {
        let dir = std::env::temp_dir().join(format!("compose-check-login-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap_or_else(|e| panic!("{e}"));
        std::fs::write(dir.join("viewer.env"), "export SHAPESERVO_ZENOH_USER=viewer\nexport SHAPESERVO_ZENOH_PASSWORD=abc123\n")
            .unwrap_or_else(|e| panic!("{e}"));
        let (user, password) = login(&dir, "viewer").unwrap_or_else(|e| panic!("{e}"));
        assert_eq!((user.as_str(), password.as_str()), ("viewer", "abc123"));
        assert!(login(&dir, "planner").is_err());
        let _ = std::fs::remove_dir_all(&dir);
    }

    #[test]
    fn the_printed_scenario_parses_back_without_an_occluder() {
        let parsed: Scenario = serde_json::from_str(&scenario_json().unwrap_or_else(|e| panic!("{e}"))).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(parsed, compose_scenario());
        assert_eq!(parsed.occluder.schedule, OccluderSchedule::Off);
    }
}
