//! The operator of the docker compose scenario (`deploy/compose/`): it drives the five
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

/// The control rate of the robot edge and the planner in `deploy/compose/config/`.
const RATE_HZ: f64 = 10.0;
/// How far the demonstrated target moves the gripper from the start, m.
const TARGET_OFFSET_M: [f64; 3] = [-0.04, 0.03, -0.03];
/// The robot edge's watchdog period and speed limit (`deploy/compose/config/robot.json`).
const WATCHDOG_S: f64 = 0.5;
const MAX_SPEED_MPS: f64 = 0.01;
/// How long a task may take to converge.
const TASK_TIMEOUT: Duration = Duration::from_secs(240);
/// How long a node may take to reconnect after a fault.
const RECONNECT_LIMIT: Duration = Duration::from_secs(30);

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
    /// (arrival, from_seq, model id)
    predictions: Vec<(Instant, u64, String)>,
    /// (arrival, seq, usable)
    observations: Vec<(Instant, u64, bool)>,
}

type Shared = Arc<Mutex<Seen>>;

fn lock(seen: &Shared) -> MutexGuard<'_, Seen> {
    seen.lock().unwrap_or_else(std::sync::PoisonError::into_inner)
}

/// Subscribes to the five streams; the subscribers live as long as the returned value.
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
    sub!(keys::prediction(cell)?, Prediction, |s, at, m| s.predictions.push((at, m.from_seq, m.model.to_string())));
    sub!(keys::observations(cell)?, Observation, |s, at, m| s.observations.push((at, m.header.seq, m.usable)));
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
    occluder_seq: u64,
    scenario: Scenario,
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
        let target = Target {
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
#[derive(Debug, Clone, Copy, PartialEq)]
enum Following {
    /// Holding still from tick `seq`, `since_last_command_s` after its last command, at
    /// `speed_mps` in that tick.
    Hold { seq: u64, since_last_command_s: f64, speed_mps: f64 },
    /// Following again from tick `seq`.
    Resume { seq: u64 },
}

fn following_events(log: &str) -> Vec<Following> {
    fn field<T: std::str::FromStr>(line: &str, name: &str) -> Option<T> {
        let rest = &line[line.find(name)? + name.len()..];
        rest.split(char::is_whitespace).next()?.parse().ok()
    }
    log.lines()
        .filter_map(|line| {
            let plain = strip_ansi(line);
            if plain.contains("no fresh command: holding still") {
                Some(Following::Hold {
                    seq: field(&plain, " seq=")?,
                    since_last_command_s: field(&plain, "since_last_command_s=")?,
                    speed_mps: field(&plain, "speed_mps=")?,
                })
            } else if plain.contains("following commands again") {
                Some(Following::Resume { seq: field(&plain, " seq=")? })
            } else {
                None
            }
        })
        .collect()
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
    println!("[compose] all four nodes alive after {:.1} s", started.elapsed().as_secs_f64());

    let camera = shapeservo_edge_camera::node::NodeConfig::for_sim(&scenario);
    let demo = shapeservo_cell::demonstrate(&scenario, &camera, Vector3::from(TARGET_OFFSET_M), 1.0 / RATE_HZ)?;
    let (start, goal) = (demo.start, demo.target);
    let mut op = Operator {
        session: session.clone(),
        cell: args.cell.clone(),
        id: NodeId::new("operator-cli")?,
        seen: seen.clone(),
        start,
        goal,
        target_seq: 0,
        occluder_seq: 0,
        scenario,
    };
    let mut report = serde_json::Map::new();
    let path = args.out.join("phases.json");
    for number in 1..=6 {
        let (name, phase) = match number {
            1 => ("1_converges", phase_converges(&mut op).await),
            2 => ("2_predictor_killed", phase_predictor_killed(&mut op, &docker).await),
            3 => ("3_robot_disconnected", phase_robot_cut_off(&mut op, &docker).await),
            4 => ("4_router_restarted", phase_router_restarted(&mut op, &docker).await),
            5 => ("5_model_hot_swap", phase_model_hot_swap(&mut op, swap_package.clone()).await),
            _ => ("6_unauthorised_command", phase_unauthorised_command(&mut op, client("viewer")?, &args.router).await),
        };
        let phase = phase.with_context(|| format!("phase {name}"))?;
        println!("[compose] {name}: {}", phase.figures);
        report.insert(name.to_owned(), phase.figures);
        // The figures so far are kept even when this phase failed.
        std::fs::write(&path, serde_json::to_string_pretty(&serde_json::Value::Object(report.clone()))?)?;
        ensure!(phase.failed.is_empty(), "phase {name}: {}", phase.failed.join("; "));
    }
    println!("[compose] all six phases passed; figures in {}", path.display());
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

/// The task converges.
async fn phase_converges(op: &mut Operator) -> anyhow::Result<Phase> {
    let sent = op.set_target(true).await?;
    let (done, error) = op.converged(sent, "phase 1").await?;
    let (missing, ticks) = ticks_without_command(&lock(&op.seen), sent, done);
    let mut failed = Vec::new();
    check(&mut failed, missing == 0, format!("{missing} of {ticks} planner ticks had no command"));
    Ok(Phase {
        figures: serde_json::json!({ "seconds": secs(done - sent), "final_error": error, "planner_ticks": ticks, "ticks_without_command": missing }),
        failed,
    })
}

/// The predictor is killed while the camera is covered: the planner falls back with no
/// tick missing a command; the predictor is started again and predictions resume by
/// themselves.
async fn phase_predictor_killed(op: &mut Operator, docker: &Docker) -> anyhow::Result<Phase> {
    let sent = op.set_target(false).await?;
    op.servoing_for(sent, Duration::from_secs(1)).await?;
    op.cover(true).await?;
    let covered = Instant::now();
    tokio::time::sleep(Duration::from_millis(1500)).await;
    let predicted_while_covered = lock(&op.seen).predictions.iter().filter(|(t, _, _)| *t >= covered).count();
    ensure!(predicted_while_covered > 0, "no predictions while the camera was covered, before the kill");
    let killed = Instant::now();
    docker.compose(&["kill", "predictor"])?;
    // The planner's local fallback: dead reckoning on Ĵ past a held shape, or on a
    // prediction from a predictor that is gone.
    let fallback_at = op
        .first_after(killed, Duration::from_secs(15), "the planner's fallback", |s, since| {
            s.statuses
                .iter()
                .find(|(t, st)| *t > since && matches!(st.fallback, FallbackState::StaleHold | FallbackState::PredictorDown))
                .map(|(t, _)| *t)
        })
        .await?;
    let fallback = lock(&op.seen).statuses.iter().find(|(t, _)| *t == fallback_at).map(|(_, st)| format!("{:?}", st.fallback));
    tokio::time::sleep(Duration::from_secs(3)).await;
    let restarted = Instant::now();
    docker.compose(&["start", "predictor"])?;
    wait_alive(&op.session, &keys::alive_role(&op.cell, keys::Role::Predictor)?, "restarted predictor", Duration::from_secs(60)).await?;
    let alive_again = Instant::now();
    // The camera holds a hidden part for at most 20 frames: by now it has no shape to
    // predict from, so predictions resume once the view clears, by themselves.
    op.cover(false).await?;
    let uncovered = Instant::now();
    let resumed_at = op
        .first_after(uncovered, Duration::from_secs(30), "predictions after the predictor's restart", |s, since| {
            s.predictions.iter().find(|(t, _, _)| *t > since).map(|(t, _, _)| *t)
        })
        .await?;
    let (missing, ticks) = ticks_without_command(&lock(&op.seen), covered, uncovered);
    let (done, error) = op.converged(sent, "phase 2").await?;
    let mut failed = Vec::new();
    check(&mut failed, missing == 0, format!("{missing} of {ticks} planner ticks had no command"));
    Ok(Phase {
        figures: serde_json::json!({
            "time_to_fallback_s": secs(fallback_at - killed), "fallback": fallback,
            "ticks_without_command": missing, "planner_ticks_covered": ticks,
            "predictor_alive_after_restart_s": secs(alive_again - restarted),
            "predictions_resumed_after_uncovering_s": secs(resumed_at - uncovered),
            "converged_s": secs(done - sent), "final_error": error,
        }),
        failed,
    })
}

/// The robot's container loses its network: it stops within its watchdog period;
/// reconnected, it follows the planner again.
async fn phase_robot_cut_off(op: &mut Operator, docker: &Docker) -> anyhow::Result<Phase> {
    let sent = op.set_target(true).await?;
    op.servoing_for(sent, Duration::from_secs(1)).await?;
    let robot = docker.container("robot")?;
    let net = docker.network("robot-net");
    let robot_log = || docker.compose(&["logs", "--no-color", "robot"]).map(|log| following_events(&log));
    let events_before = robot_log()?.len();
    let before = lock(&op.seen).states.last().map(|(_, s)| s.clone()).context("no robot state before the cut")?;
    Docker::run("docker", &["network", "disconnect", &net, &robot])?;
    tokio::time::sleep(Duration::from_secs(3)).await;
    Docker::run("docker", &["network", "connect", "--alias", "robot", &net, &robot])?;
    let reconnected = Instant::now();
    let following_at = op
        .first_after(reconnected, RECONNECT_LIMIT, "the robot following commands again", |s, since| {
            s.states.iter().find(|(t, st)| *t > since && st.mode == RobotMode::Running).map(|(t, _)| *t)
        })
        .await?;
    tokio::time::sleep(Duration::from_millis(500)).await;
    // The robot's own account of the cut, from its log: the tick it held still and the
    // tick it followed commands again.
    let events = robot_log()?;
    let mut after_cut = events.iter().skip(events_before);
    let (hold_seq, time_to_stop, speed_at_hold) = after_cut
        .find_map(|e| match *e {
            Following::Hold { seq, since_last_command_s, speed_mps } => Some((seq, since_last_command_s, speed_mps)),
            Following::Resume { .. } => None,
        })
        .context("the robot edge logged no hold during the cut")?;
    let resume_seq = after_cut
        .find_map(|e| match *e {
            Following::Resume { seq } => Some(seq),
            Following::Hold { .. } => None,
        })
        .context("the robot edge logged no resume after the cut")?;
    // Its states over the cut arrive late, when Zenoh kept them queued while the link
    // was down: where it was when it held, and at the end of the hold. When they were
    // dropped instead, the first state after the hold stands for both.
    let (at_hold, at_end, delivered) = {
        let s = lock(&op.seen);
        let held: Vec<&RobotState> =
            s.states.iter().map(|(_, st)| st).filter(|st| st.header.seq >= hold_seq && st.header.seq < resume_seq).collect();
        let first = held.iter().min_by_key(|st| st.header.seq).map(|st| (*st).clone());
        let last = held.iter().max_by_key(|st| st.header.seq).map(|st| (*st).clone());
        match (first, last) {
            (Some(first), Some(last)) => (first, last, held.len()),
            _ => {
                let next = s.states.iter().map(|(_, st)| st).filter(|st| st.header.seq >= hold_seq).min_by_key(|st| st.header.seq);
                let next = next.cloned().context("no robot state since the hold")?;
                (next.clone(), next, 0)
            }
        }
    };
    let position = |st: &RobotState| Vector3::from(st.position_m);
    let drift = (position(&at_end) - position(&before)).norm();
    let moved_while_held = (position(&at_end) - position(&at_hold)).norm();
    let speed_before = Vector3::from(before.applied_velocity_mps).norm();
    let held_s = (resume_seq - hold_seq) as f64 / RATE_HZ;
    let drift_limit = MAX_SPEED_MPS * 3f64.sqrt() * (WATCHDOG_S + 2.0 / RATE_HZ);
    let (done, error) = op.converged(sent, "phase 3").await?;
    let mut failed = Vec::new();
    check(&mut failed, held_s >= 1.0, format!("the robot held still for only {held_s} s of a 3 s cut: was it cut off?"));
    check(&mut failed, time_to_stop <= WATCHDOG_S, format!("the robot held still {time_to_stop} s after its last command"));
    check(&mut failed, speed_at_hold <= 1e-9, format!("the robot was still moving at {speed_at_hold} m/s when it held"));
    check(&mut failed, moved_while_held <= 1e-6, format!("the robot moved {moved_while_held} m while it held still"));
    check(&mut failed, drift <= drift_limit, format!("the robot drifted {drift} m while cut off (limit {drift_limit} m)"));
    Ok(Phase {
        figures: serde_json::json!({
            "time_to_stop_s": time_to_stop, "speed_at_hold_mps": speed_at_hold, "held_s": held_s,
            "states_of_the_hold_delivered": delivered,
            "speed_before_cut_mps": speed_before, "moved_while_held_m": moved_while_held,
            "drift_m": drift, "drift_limit_m": drift_limit, "drift_if_not_stopped_m": speed_before * held_s,
            "following_again_after_reconnect_s": secs(following_at.saturating_duration_since(reconnected)),
            "converged_s": secs(done - sent), "final_error": error,
        }),
        failed,
    })
}

/// The router restarts during a task: every node reconnects by itself.
async fn phase_router_restarted(op: &mut Operator, docker: &Docker) -> anyhow::Result<Phase> {
    let sent = op.set_target(false).await?;
    op.servoing_for(sent, Duration::from_secs(1)).await?;
    docker.compose(&["restart", "-t", "1", "router"])?;
    let up = Instant::now();
    let mut figures = serde_json::Map::new();
    for (what, pick) in [
        ("robot_state", (|s: &Seen, t: Instant| s.states.iter().find(|(a, _)| *a > t).map(|(a, _)| *a)) as fn(&Seen, Instant) -> Option<Instant>),
        ("observation", |s, t| s.observations.iter().find(|(a, _, _)| *a > t).map(|(a, _, _)| *a)),
        ("command", |s, t| s.commands.iter().find(|(a, _, _)| *a > t).map(|(a, _, _)| *a)),
        ("prediction", |s, t| s.predictions.iter().find(|(a, _, _)| *a > t).map(|(a, _, _)| *a)),
    ] {
        let at = op.first_after(up, RECONNECT_LIMIT, &format!("{what} after the router restart"), pick).await?;
        figures.insert(format!("{what}_after_s"), serde_json::json!(secs(at.saturating_duration_since(up))));
    }
    let (done, error) = op.converged(sent, "phase 4").await?;
    figures.insert("converged_s".into(), serde_json::json!(secs(done - sent)));
    figures.insert("final_error".into(), serde_json::json!(error));
    Ok(Phase { figures: serde_json::Value::Object(figures), failed: Vec::new() })
}

/// A model is hot-swapped during a task: no prediction lost, and the new model serves.
async fn phase_model_hot_swap(op: &mut Operator, package: Vec<u8>) -> anyhow::Result<Phase> {
    let sent = op.set_target(true).await?;
    op.servoing_for(sent, Duration::from_secs(1)).await?;
    tokio::time::sleep(Duration::from_secs(2)).await;
    let predictor = PredictorId::new("gpu0")?;
    let push_at = Instant::now();
    let reply = shapeservo_deploy::model::request(&op.session, &predictor, &op.id, ModelAction::Push { package }, Duration::from_secs(60)).await?;
    let replied = Instant::now();
    ensure!(reply.ok, "the predictor refused the model: {}", reply.message);
    let new_model = reply.active.as_ref().map(|m| m.id.to_string()).context("no active model in the reply")?;
    tokio::time::sleep(Duration::from_secs(2)).await;
    let window_end = Instant::now();
    let (lost, lost_before, asked, asked_before, served_by_new) = {
        let s = lock(&op.seen);
        // Every observation the planner answered with a command gives the predictor all
        // three inputs; one with no prediction from it is lost.
        let commanded: BTreeSet<u64> = s.commands.iter().map(|(_, _, q)| *q).collect();
        let predicted: BTreeSet<u64> = s.predictions.iter().map(|(_, from, _)| *from).collect();
        // The lost ticks in [from, to), with their arrival relative to the push (s), and
        // how many ticks there were.
        let lost_in = |from: Instant, to: Instant| {
            let asked: Vec<(u64, Instant)> = s
                .observations
                .iter()
                .filter(|(t, q, usable)| *t >= from && *t < to && *usable && commanded.contains(q))
                .map(|(t, q, _)| (*q, *t))
                .collect();
            let lost: Vec<(u64, f64)> =
                asked.iter().filter(|(q, _)| !predicted.contains(q)).map(|(q, t)| (*q, signed_secs(*t, push_at))).collect();
            (lost, asked.len())
        };
        let (lost_before, asked_before) = lost_in(push_at - (window_end - push_at), push_at);
        // The last half second is left out: its predictions may still be on their way.
        let (lost, asked) = lost_in(push_at, window_end - Duration::from_millis(500));
        let served_by_new = s.predictions.iter().filter(|(t, _, m)| *t > push_at && *m == new_model).count();
        (lost, lost_before, asked, asked_before, served_by_new)
    };
    let (done, error) = op.converged(sent, "phase 5").await?;
    let mut failed = Vec::new();
    check(&mut failed, served_by_new > 0, "no prediction came from the new model".into());
    check(&mut failed, lost.is_empty(), format!("{} predictions lost over the swap", lost.len()));
    Ok(Phase {
        figures: serde_json::json!({
            "new_model": new_model, "swap_request_s": secs(replied - push_at),
            "predictions_lost": lost.len(), "lost_seq_and_s_after_push": lost, "ticks_over_the_swap": asked,
            "predictions_lost_in_as_long_before": lost_before.len(), "ticks_before": asked_before,
            "predictions_from_the_new_model": served_by_new,
            "converged_s": secs(done - sent), "final_error": error,
        }),
        failed,
    })
}

/// An unauthorised client's commands are refused: the viewer's login, forging the
/// planner's name, and a client with no login at all.
async fn phase_unauthorised_command(op: &mut Operator, viewer: ZenohArgs, router: &str) -> anyhow::Result<Phase> {
    let intruder = tokio::time::timeout(Duration::from_secs(30), viewer.open()).await.context("the viewer's session")??;
    let first_forged = 1u64 << 40;
    let sent_at = Instant::now();
    for i in 0..20u64 {
        let now = now_ns();
        let cmd = VelocityCommand {
            header: Header::at(MessageKind::VelocityCommand, first_forged + i, NodeId::new("planner")?, now),
            velocity_mps: vec![MAX_SPEED_MPS, 0.0, 0.0],
            valid_until_ns: now + 300_000_000,
            observation_seq: first_forged + i,
        };
        // The router drops these without telling the sender; a put error is no refusal.
        let _ = intruder.put(keys::command(&op.cell)?, encode(&cmd)?).await;
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    tokio::time::sleep(Duration::from_secs(1)).await;
    let (applied, states_seen) = {
        let s = lock(&op.seen);
        let after: Vec<&RobotState> = s.states.iter().filter(|(t, _)| *t > sent_at).map(|(_, st)| st).collect();
        (after.iter().filter(|st| st.last_command_seq.is_some_and(|q| q >= first_forged)).count(), after.len())
    };
    let _ = intruder.close().await;
    let mut anonymous = ZenohArgs::loopback(op.cell.clone(), Mode::Client, vec![], vec![router.to_owned()]).zenoh_config()?;
    anonymous.insert_json5("connect/timeout_ms", "2000").map_err(anyhow::Error::msg)?;
    anonymous
        .insert_json5("connect/retry", r#"{"period_init_ms": 500, "period_max_ms": 500, "period_increase_factor": 1.0}"#)
        .map_err(anyhow::Error::msg)?;
    let anonymous_session = tokio::time::timeout(Duration::from_secs(8), async { zenoh::open(anonymous).await }).await;
    let anonymous_refused = matches!(anonymous_session, Ok(Err(_)) | Err(_));
    let mut failed = Vec::new();
    check(&mut failed, states_seen > 0, "no robot state while the intruder sent commands".into());
    check(&mut failed, applied == 0, format!("{applied} robot states show a forged command applied"));
    check(&mut failed, anonymous_refused, "a client with no login got a session".into());
    Ok(Phase {
        figures: serde_json::json!({
            "forged_commands_sent": 20, "applied": applied, "robot_states_watched": states_seen,
            "session_without_login_refused": anonymous_refused,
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
                   \u{1b}[3msince_last_command_s\u{1b}[0m\u{1b}[2m=\u{1b}[0m0.15 \u{1b}[3mspeed_mps\u{1b}[0m\u{1b}[2m=\u{1b}[0m0\n\
                   robot_1 | INFO other line seq=3\n\
                   robot_1 | INFO following commands again seq=50 command=Some(49)\n\
                   robot_1 | INFO no fresh command: holding still seq=90 since_last_command_s=0.2 speed_mps=0.001\n";
        assert_eq!(
            following_events(log),
            vec![
                Following::Hold { seq: 41, since_last_command_s: 0.15, speed_mps: 0.0 },
                Following::Resume { seq: 50 },
                Following::Hold { seq: 90, since_last_command_s: 0.2, speed_mps: 0.001 },
            ]
        );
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
