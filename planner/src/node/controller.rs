//! The node's logic without the transport: decode and check what arrived
//! ([`Inbox`]), map it onto [`ControlCore`]'s types and back onto wire
//! messages ([`NodeController`]). The Zenoh loop in `node/mod.rs` only moves
//! bytes in and out, so everything here is testable without a network.

use std::collections::BTreeSet;
use std::time::Duration;

use nalgebra::{DVector, Vector3};
use serde::{Deserialize, Serialize};
use shapeservo_protocol as protocol;
use shapeservo_protocol::{
    FallbackState, FeatureSpecRef, FilledFrom, Header, MessageKind, ModelId, NodeId,
    PlannerState, PlannerStatus, RobotMode, SolverOutcome, VelocityCommand,
};

use crate::control::{
    Clock, ControlCore, FeatureSource, FeedbackKind, Observation, Phase, TickInput, TickLog,
};
use crate::error::PlannerError;
use crate::mpc::MpcSolveStatus;
use crate::node::config::NodeConfig;

pub use shapeservo_protocol::clock::EpochClock;

fn nanos(d: Duration) -> u64 {
    u64::try_from(d.as_nanos()).unwrap_or(u64::MAX)
}

/// Counters of the messages the node received, by what happened to them.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct InboxCounters {
    /// Observations that failed to decode (malformed, NaN, wrong dimension…).
    pub observation_decode_errors: u64,
    /// Robot states that failed to decode.
    pub robot_state_decode_errors: u64,
    /// Targets that failed to decode.
    pub target_decode_errors: u64,
    /// Active-model messages that failed to decode.
    pub model_decode_errors: u64,
    /// Observations replaced by a newer one before a tick used them.
    pub observations_superseded: u64,
}

/// A robot state with the time it arrived (the node's clock).
#[derive(Debug, Clone, PartialEq)]
pub struct ReceivedRobotState {
    /// The message.
    pub state: protocol::RobotState,
    /// Arrival time, in the node clock's time base.
    pub received_at: Duration,
}

/// An observation with when it was captured, on the node's clock: its arrival, less the
/// camera's own time from capture to publication (both on the camera's clock), less how
/// much later than the camera's fastest recent observation it arrived
/// ([`SenderClock`](shapeservo_protocol::clock::SenderClock)). Its age never rests on the
/// camera's clock agreeing with the planner's.
#[derive(Debug, Clone, PartialEq)]
pub struct ReceivedObservation {
    pub observation: protocol::Observation,
    /// Capture time, in the node clock's time base.
    pub captured_at: Duration,
}

/// What arrived since the last tick. Subscriber callbacks write here; the
/// tick takes a [`TickInbox`] out of it.
#[derive(Debug, Default)]
pub struct Inbox {
    observation: Option<ReceivedObservation>,
    /// Per camera node: how late its observations arrive.
    camera_clocks: std::collections::BTreeMap<String, shapeservo_protocol::clock::SenderClock>,
    robot_state: Option<ReceivedRobotState>,
    target: Option<protocol::Target>,
    predictors: BTreeSet<String>,
    predictor_model: Option<ModelId>,
    counters: InboxCounters,
}

/// One tick's view of the inbox.
#[derive(Debug, Clone, Default)]
pub struct TickInbox {
    /// The newest observation since the last tick, if any.
    pub observation: Option<ReceivedObservation>,
    /// The newest robot state ever received (it is not consumed).
    pub robot_state: Option<ReceivedRobotState>,
    /// A target that arrived since the last tick.
    pub target: Option<protocol::Target>,
    /// Whether at least one predictor liveliness token is present.
    pub predictor_alive: bool,
    /// The model named by the latest `ActiveModel`.
    pub predictor_model: Option<ModelId>,
    /// Receive counters.
    pub counters: InboxCounters,
}

impl Inbox {
    /// An empty inbox.
    pub fn new() -> Self {
        Self::default()
    }

    /// An observation payload, received at `now` (the node clock). A bad one is logged,
    /// counted and dropped.
    pub fn on_observation(&mut self, key: &str, bytes: &[u8], now: Duration) {
        match protocol::decode::<protocol::Observation>(bytes) {
            Err(error) => {
                self.counters.observation_decode_errors += 1;
                tracing::warn!(%key, %error, "bad observation dropped");
            }
            Ok(obs) => {
                let lag = self
                    .camera_clocks
                    .entry(obs.header.sender.to_string())
                    .or_default()
                    .observe(obs.header.stamp_ns, u64::try_from(now.as_nanos()).unwrap_or(u64::MAX));
                let in_camera = Duration::from_nanos(obs.header.stamp_ns.saturating_sub(obs.capture_stamp_ns));
                let captured_at = now.saturating_sub(in_camera).saturating_sub(lag);
                // Keep the newest capture: an older frame arriving late
                // must not replace a newer one (both stamps are the camera's).
                let newer = self
                    .observation
                    .as_ref()
                    .is_none_or(|held| obs.capture_stamp_ns > held.observation.capture_stamp_ns);
                if self.observation.is_some() {
                    self.counters.observations_superseded += 1;
                }
                if newer {
                    self.observation = Some(ReceivedObservation { observation: obs, captured_at });
                }
            }
        }
    }

    /// A robot-state payload, received at `now` (the node clock).
    pub fn on_robot_state(&mut self, key: &str, bytes: &[u8], now: Duration) {
        match protocol::decode::<protocol::RobotState>(bytes) {
            Err(error) => {
                self.counters.robot_state_decode_errors += 1;
                tracing::warn!(%key, %error, "bad robot state dropped");
            }
            Ok(state) => {
                self.robot_state = Some(ReceivedRobotState {
                    state,
                    received_at: now,
                })
            }
        }
    }

    /// A target payload.
    pub fn on_target(&mut self, key: &str, bytes: &[u8]) {
        match protocol::decode::<protocol::Target>(bytes) {
            Err(error) => {
                self.counters.target_decode_errors += 1;
                tracing::warn!(%key, %error, "bad target dropped");
            }
            Ok(target) => self.target = Some(target),
        }
    }

    /// An `ActiveModel` payload.
    pub fn on_active_model(&mut self, key: &str, bytes: &[u8]) {
        match protocol::decode::<protocol::ActiveModel>(bytes) {
            Err(error) => {
                self.counters.model_decode_errors += 1;
                tracing::warn!(%key, %error, "bad active-model message dropped");
            }
            Ok(active) => self.predictor_model = Some(active.info.id),
        }
    }

    /// A predictor liveliness token appeared (`alive`) or went away.
    pub fn on_predictor_token(&mut self, key: &str, alive: bool) {
        let changed = if alive {
            self.predictors.insert(key.to_owned())
        } else {
            self.predictors.remove(key)
        };
        if changed {
            tracing::info!(%key, alive, predictors = self.predictors.len(), "predictor liveliness");
        }
    }

    /// Takes what this tick needs: the observation and the target are
    /// consumed, the robot state and the liveliness stay.
    pub fn take(&mut self) -> TickInbox {
        TickInbox {
            observation: self.observation.take(),
            robot_state: self.robot_state.clone(),
            target: self.target.take(),
            predictor_alive: !self.predictors.is_empty(),
            predictor_model: self.predictor_model.clone(),
            counters: self.counters,
        }
    }
}

/// Why a tick held still without running the control core.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum HoldReason {
    /// No target accepted yet.
    NoTarget,
    /// No robot state received yet.
    NoRobotState,
    /// The newest robot state is older than `max_robot_state_age_s`.
    StaleRobotState,
    /// The robot reports that it is emergency-stopped or disconnected.
    RobotNotRunning,
}

/// The node's own counters (the core's are in [`TickLog`] / its status).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct NodeCounters {
    /// Ticks run (= commands produced).
    pub ticks: u64,
    /// Ticks that held still without running the core.
    pub holds: u64,
    /// Observations whose feature spec did not match the target's.
    pub spec_mismatches: u64,
    /// Observations marked not usable by the camera.
    pub unusable_observations: u64,
    /// Targets rejected (spec or dimension mismatch, core build failure).
    pub rejected_targets: u64,
    /// Ticks that sent a safe action instead of an MPC solution.
    pub safe_actions: u64,
    /// Run-log writes that failed.
    pub run_log_errors: u64,
    /// Publications that failed.
    pub publish_errors: u64,
}

/// One line of the run log (JSON Lines).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunLogRecord {
    /// Node tick, the `seq` of this tick's command and status.
    pub seq: u64,
    /// Node clock at the tick, ns since the Unix epoch.
    pub stamp_ns: u64,
    /// The state published in the status.
    pub state: PlannerState,
    /// The fallback published in the status.
    pub fallback: FallbackState,
    /// Why the tick held still without the core, if it did.
    pub hold: Option<HoldReason>,
    /// The command sent, m/s.
    pub velocity_mps: [f64; 3],
    /// Its deadline, ns since the Unix epoch.
    pub valid_until_ns: u64,
    /// The observation the command answers.
    pub observation_seq: u64,
    /// Receive counters.
    pub inbox: InboxCounters,
    /// Node counters.
    pub node: NodeCounters,
    /// The control core's record, on ticks that ran it.
    pub core: Option<TickLog>,
}

/// What one tick produces: the two messages and the log line.
#[derive(Debug, Clone, PartialEq)]
pub struct NodeTick {
    /// The velocity command (always present).
    pub command: VelocityCommand,
    /// The status.
    pub status: PlannerStatus,
    /// The run-log record.
    pub record: RunLogRecord,
}

/// Maps wire messages onto [`ControlCore`] and its output back onto wire
/// messages, one tick at a time.
pub struct NodeController<C: Clock + Clone> {
    config: NodeConfig,
    node_id: NodeId,
    clock: C,
    core: Option<ControlCore<C>>,
    spec: Option<FeatureSpecRef>,
    target: Option<DVector<f64>>,
    seq: u64,
    observation_seq: u64,
    last_real_at: Duration,
    counters: NodeCounters,
}

impl<C: Clock + Clone> std::fmt::Debug for NodeController<C> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("NodeController")
            .field("node_id", &self.node_id)
            .field("spec", &self.spec)
            .field("seq", &self.seq)
            .field("counters", &self.counters)
            .finish()
    }
}

fn planner_state(phase: Phase) -> PlannerState {
    match phase {
        Phase::WaitingForFeatures => PlannerState::Waiting,
        Phase::Exploring => PlannerState::Exploring,
        // Still working on the task: holding still to check the error at rest, or
        // waiting for a view of the whole object to confirm a rest on filled shapes.
        Phase::Servoing | Phase::Settling | Phase::Confirming => PlannerState::Servoing,
        Phase::Done => PlannerState::Converged,
        Phase::BlindStop => PlannerState::BlindStop,
        // The wire has no failed state; a failed exploration holds still
        // and waits for a new target, which restarts it.
        Phase::Failed => PlannerState::Waiting,
    }
}

fn fallback_state(feedback: FeedbackKind, unusable: bool) -> FallbackState {
    match feedback {
        FeedbackKind::Observed | FeedbackKind::Filled => FallbackState::None,
        FeedbackKind::DeadReckonedStaleHold => FallbackState::StaleHold,
        FeedbackKind::DeadReckonedPredictorDown => FallbackState::PredictorDown,
        _ if unusable => FallbackState::Unusable,
        // Missing, late, repeated and rejected all mean "no fresh
        // observation before the deadline" on the wire; the run log keeps
        // the core's exact reason.
        _ => FallbackState::Missing,
    }
}

fn solver_outcome(status: Option<MpcSolveStatus>) -> SolverOutcome {
    match status {
        None => SolverOutcome::NotRun,
        Some(MpcSolveStatus::Solved) => SolverOutcome::Solved,
        Some(MpcSolveStatus::AlmostSolved) => SolverOutcome::AlmostSolved,
        // The core folds iteration, time and progress limits into one status.
        Some(MpcSolveStatus::LimitReached) => SolverOutcome::MaxIterations,
        Some(MpcSolveStatus::Infeasible) => SolverOutcome::Infeasible,
        Some(MpcSolveStatus::NumericalError | MpcSolveStatus::SetupError) => {
            SolverOutcome::NumericalError
        }
    }
}

fn feature_source(filled_from: &FilledFrom) -> FeatureSource {
    match filled_from {
        FilledFrom::None => FeatureSource::FullyVisible,
        FilledFrom::Prediction { .. } => FeatureSource::FilledFromFreshPrediction,
        FilledFrom::Hold => FeatureSource::FilledFromStaleHold,
    }
}

fn micros(seconds: f64) -> u64 {
    if seconds.is_finite() && seconds > 0.0 {
        (seconds * 1e6).round() as u64
    } else {
        0
    }
}

impl<C: Clock + Clone> NodeController<C> {
    /// Builds the controller. The control core itself is built once the
    /// feature dimension is known: from `config.feature_spec`, or else from
    /// the first target.
    pub fn new(config: NodeConfig, node_id: NodeId, clock: C) -> Result<Self, PlannerError> {
        config.validate()?;
        let now = clock.now();
        let mut controller = Self {
            spec: config.feature_spec,
            config,
            node_id,
            clock,
            core: None,
            target: None,
            seq: 0,
            observation_seq: 0,
            last_real_at: now,
            counters: NodeCounters::default(),
        };
        if let Some(spec) = controller.spec {
            controller.core = Some(controller.build_core(spec.dim as usize)?);
        }
        Ok(controller)
    }

    /// The node's counters.
    pub fn counters(&self) -> NodeCounters {
        self.counters
    }

    /// The locked feature spec, once known.
    pub fn feature_spec(&self) -> Option<FeatureSpecRef> {
        self.spec
    }

    /// The control core, once built.
    pub fn core(&self) -> Option<&ControlCore<C>> {
        self.core.as_ref()
    }

    /// The node's clock.
    pub fn clock(&self) -> &C {
        &self.clock
    }

    /// The tick period, seconds.
    pub fn period_s(&self) -> f64 {
        self.config.planner.control.period_s
    }

    /// How often the run log is flushed, in ticks.
    pub fn run_log_flush_every(&self) -> u32 {
        self.config.run_log_flush_every
    }

    /// Counts a failed publication or log write (the loop reports them).
    pub fn count_publish_error(&mut self) {
        self.counters.publish_errors += 1;
    }

    /// Counts a failed run-log write.
    pub fn count_run_log_error(&mut self) {
        self.counters.run_log_errors += 1;
    }

    fn build_core(&self, dim: usize) -> Result<ControlCore<C>, PlannerError> {
        ControlCore::new(
            self.config.planner.clone(),
            dim,
            self.clock.clone(),
            self.config.initial_jacobian_matrix(),
        )
    }

    fn accept_target(&mut self, target: protocol::Target) {
        let spec = target.feature_spec;
        if let Some(locked) = self.spec
            && locked != spec
        {
            self.counters.rejected_targets += 1;
            tracing::warn!(
                ?spec, ?locked,
                "target rejected: its feature spec differs from the planner's"
            );
            return;
        }
        if self.core.is_none() {
            match self.build_core(spec.dim as usize) {
                Ok(core) => self.core = Some(core),
                Err(error) => {
                    self.counters.rejected_targets += 1;
                    tracing::warn!(%error, ?spec, "target rejected: cannot build the control core for it");
                    return;
                }
            }
        }
        if target.tolerance.is_some() {
            tracing::debug!("target tolerance ignored; planner.control.done_threshold applies");
        }
        if let Some(core) = self.core.as_mut()
            && core.phase() == Phase::Failed
        {
            tracing::info!("new target: restarting after a failed exploration");
            core.restart();
        }
        tracing::info!(seq = target.header.seq, sender = %target.header.sender, "target accepted");
        self.spec = Some(spec);
        self.target = Some(DVector::from_vec(target.features));
    }

    /// Runs one tick on what arrived since the last one. Always returns a
    /// command: zero velocity whenever the core cannot or must not run.
    pub fn tick(&mut self, inbox: TickInbox) -> NodeTick {
        let now = self.clock.now();
        let seq = self.seq;
        self.seq += 1;
        self.counters.ticks += 1;

        if let Some(target) = inbox.target {
            self.accept_target(target);
        }

        // Observation: unusable or of another spec means none this tick.
        let mut unusable = false;
        let mut observation = None;
        let mut observation_seq = None;
        if let Some(ReceivedObservation { observation: obs, captured_at }) = inbox.observation {
            if !obs.usable {
                unusable = true;
                self.counters.unusable_observations += 1;
            } else if self.spec.is_some_and(|spec| spec != obs.feature_spec) {
                self.counters.spec_mismatches += 1;
                tracing::warn!(
                    seq = obs.header.seq, spec = ?obs.feature_spec, expected = ?self.spec,
                    "observation rejected: feature spec mismatch"
                );
            } else {
                observation_seq = Some(obs.header.seq);
                observation = Some(Observation {
                    features: DVector::from_vec(obs.features),
                    captured_at,
                    source: feature_source(&obs.filled_from),
                });
            }
        }

        let hold = match (&self.target, &inbox.robot_state) {
            (None, _) => Some(HoldReason::NoTarget),
            (_, None) => Some(HoldReason::NoRobotState),
            (_, Some(rs))
                if now.saturating_sub(rs.received_at).as_secs_f64()
                    > self.config.max_robot_state_age_s =>
            {
                Some(HoldReason::StaleRobotState)
            }
            (_, Some(rs))
                if matches!(
                    rs.state.mode,
                    RobotMode::EmergencyStopped | RobotMode::Disconnected
                ) =>
            {
                Some(HoldReason::RobotNotRunning)
            }
            _ => None,
        };

        let validity = Duration::from_secs_f64(self.config.planner.control.command_validity_s);

        let (velocity, valid_until, state, fallback, solver, timings, safe, log, error_norm, q3) =
            match (hold, self.core.as_mut(), self.target.as_ref(), &inbox.robot_state) {
                (None, Some(core), Some(target), Some(rs)) => {
                    let out = core.tick(&TickInput {
                        observation: observation.as_ref(),
                        robot_position: Vector3::from(rs.state.position_m),
                        target,
                        predictor_alive: inbox.predictor_alive,
                    });
                    let feedback = out.status.feedback;
                    if matches!(feedback, FeedbackKind::Observed | FeedbackKind::Filled) {
                        self.last_real_at = now;
                    }
                    // The command answers the newest usable observation, also one the core
                    // only dead-reckoned past (a stale hold): the predictor pairs them to
                    // predict the next frame, and a prediction from the held shape is what
                    // ends the hold.
                    if let Some(s) = observation_seq {
                        self.observation_seq = s;
                    }
                    let phase = out.status.phase;
                    let safe = matches!(
                        phase,
                        Phase::WaitingForFeatures | Phase::BlindStop | Phase::Failed
                    ) || feedback == FeedbackKind::None
                        || out.status.mpc.is_some_and(MpcSolveStatus::is_fallback);
                    (
                        out.command.velocity_mps,
                        out.command.valid_until,
                        planner_state(phase),
                        fallback_state(feedback, unusable),
                        solver_outcome(out.status.mpc),
                        out.status.timings,
                        safe,
                        Some(out.log),
                        out.status.error_norm,
                        out.status.q3,
                    )
                }
                _ => {
                    self.counters.holds += 1;
                    let fallback = if unusable {
                        FallbackState::Unusable
                    } else if observation.is_none() {
                        FallbackState::Missing
                    } else {
                        FallbackState::None
                    };
                    (
                        Vector3::zeros(),
                        now + validity,
                        PlannerState::Waiting,
                        fallback,
                        SolverOutcome::NotRun,
                        Default::default(),
                        true,
                        None,
                        None,
                        self.core.as_ref().and_then(|c| c.jacobian()).map(crate::manipulability_q3),
                    )
                }
            };
        if safe {
            self.counters.safe_actions += 1;
        }
        // The core counts features it rejected (wrong length, NaN); the
        // codec and the spec check stop those first, but they stay counted.
        let rejected_core = self
            .core
            .as_ref()
            .map_or(0, |c| c.counters().rejected_observations);
        let rejected_observations = inbox.counters.observation_decode_errors
            + self.counters.spec_mismatches
            + rejected_core;

        let stamp_ns = nanos(now);
        let velocity = if velocity.iter().all(|v| v.is_finite()) {
            velocity
        } else {
            Vector3::zeros()
        };
        let velocity_mps = [velocity[0], velocity[1], velocity[2]];
        let command = VelocityCommand {
            header: Header::at(MessageKind::VelocityCommand, seq, self.node_id.clone(), stamp_ns),
            velocity_mps: velocity_mps.to_vec(),
            valid_until_ns: nanos(valid_until),
            observation_seq: self.observation_seq,
        };
        let status = PlannerStatus {
            header: Header::at(MessageKind::PlannerStatus, seq, self.node_id.clone(), stamp_ns),
            state,
            error_norm: error_norm.filter(|e| e.is_finite()),
            // No Ĵ yet: no conditioning to report; infinity is the wire's
            // "unbounded", NaN is never sent.
            q3: q3.filter(|q| !q.is_nan()).unwrap_or(f64::INFINITY),
            fallback,
            blind_for_s: now.saturating_sub(self.last_real_at).as_secs_f64(),
            solver,
            solve_time_us: micros(timings.mpc_s),
            tick_time_us: micros(timings.total_s),
            safe_actions: self.counters.safe_actions,
            rejected_observations,
            predictor_model: inbox.predictor_model.filter(|_| inbox.predictor_alive),
        };
        let record = RunLogRecord {
            seq,
            stamp_ns,
            state,
            fallback,
            hold,
            velocity_mps,
            valid_until_ns: command.valid_until_ns,
            observation_seq: command.observation_seq,
            inbox: inbox.counters,
            node: self.counters,
            core: log,
        };
        NodeTick {
            command,
            status,
            record,
        }
    }
}
