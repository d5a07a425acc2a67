//! The robot edge node on Zenoh: commands and emergency stops in, robot
//! state (and, with the sim driver, world state) out, one tick at a fixed
//! rate.
//!
//! The wire side trusts nothing it receives. Each payload on the command key
//! is decoded with the protocol codec; a payload that fails (garbage, NaN,
//! wrong dimension, another message) is logged, counted in the governor's
//! counters and dropped. A command from a sender other than the configured
//! planner is counted and dropped on receipt, before it can take a place in
//! the queue. Everything that remains still goes through the
//! [`SafetyGovernor`](crate::SafetyGovernor), which repeats every check.
//!
//! Time: a command's `valid_until_ns` is a wall-clock deadline set by the
//! planner. It is mapped once, on receipt, onto the edge's monotonic clock as
//! `now_edge + (valid_until_ns − now_wall)`, so later wall-clock jumps on
//! the edge cannot extend a command. The mapping trusts the two machines'
//! wall clocks to agree (NTP or PTP); the watchdog bounds motion whatever
//! they say.
//!
//! Driver calls may block (an RTDE read waits up to `io_timeout_s`; a sim
//! step solves an equilibrium), so each runs on tokio's blocking pool and
//! never on the thread that serves Zenoh callbacks.

use std::future::Future;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::time::Duration;

use shapeservo_protocol as protocol;
use shapeservo_protocol::keys::{self, Role};
use shapeservo_protocol::{CellId, Header, MessageKind, NodeId, RobotId};
use shapeservo_sim::{ObjectKind, StepReport, World};
use tokio::sync::mpsc;

use crate::clock::{Clock, MonotonicClock};
use crate::driver::RobotDriver;
use crate::edge::{RobotEdge, RobotStatus};
use crate::error::RobotError;
use crate::governor::{PayloadFault, SafetyCounters, SafetyEvent, VelocityCommand};
use shapeservo_protocol::session::subscribe_decoded;

mod config;
mod driver;
mod mapping;

pub use config::NodeConfig;
pub use driver::{EdgeDriver, NodeDriver};
use mapping::is_clamp;
pub use mapping::{deadline_on_edge_clock, governor_command, payload_fault, protocol_counters, protocol_events, protocol_mode};

/// What [`run_node`] hands back when it stops.
#[derive(Debug)]
pub struct NodeExit<D> {
    /// The driver, stopped.
    pub driver: D,
    /// Ticks run.
    pub ticks: u64,
    /// The governor's totals.
    pub counters: SafetyCounters,
    /// Commands dropped because the queue between Zenoh and the tick loop
    /// was full (a flood from an allowed sender).
    pub queue_overflows: u64,
}

/// Refusals counted in the Zenoh callbacks, folded into the governor at the
/// next tick. Atomics, so that a flood of bad payloads costs a counter
/// increment each and never queues.
#[derive(Debug, Default)]
struct Intake {
    non_finite: AtomicU64,
    wrong_dimension: AtomicU64,
    undecodable: AtomicU64,
    unauthorised: AtomicU64,
    overflow: AtomicU64,
    /// An engage request found the e-stop queue full; engage anyway.
    engage_pending: AtomicBool,
}

impl Intake {
    fn count_fault(&self, fault: PayloadFault) {
        let counter = match fault {
            PayloadFault::NonFinite => &self.non_finite,
            PayloadFault::WrongDimension => &self.wrong_dimension,
            PayloadFault::Undecodable => &self.undecodable,
        };
        counter.fetch_add(1, Ordering::Relaxed);
    }

    fn fold_into<D: RobotDriver>(&self, edge: &mut RobotEdge<D>) {
        let faults = [
            (&self.non_finite, PayloadFault::NonFinite),
            (&self.wrong_dimension, PayloadFault::WrongDimension),
            (&self.undecodable, PayloadFault::Undecodable),
        ];
        for (counter, fault) in faults {
            for _ in 0..counter.swap(0, Ordering::Relaxed) {
                edge.record_payload_fault(fault);
            }
        }
        for _ in 0..self.unauthorised.swap(0, Ordering::Relaxed) {
            edge.record_unauthorised();
        }
    }
}

/// A command as received: the governor's input and its receipt time on the
/// edge clock.
#[derive(Debug)]
struct Received {
    received_s: f64,
    command: VelocityCommand,
}

#[derive(Debug)]
struct StopRequest {
    engage: bool,
    sender: NodeId,
    reason: String,
}

const COMMAND_QUEUE: usize = 64;
const ESTOP_QUEUE: usize = 16;
const OCCLUDER_QUEUE: usize = 16;
/// A clock offset to the planner past which the node says so, once (ns).
const OFFSET_WARNING_NS: i128 = 100_000_000;
/// A command stamped further than this from this machine's clock, either way, is refused
/// as expired (ns): no planner's clock is a minute off, but a recording's commands played
/// back into a cell with no planner are, and must not move the arm.
const STAMP_REFUSAL_NS: i128 = 60_000_000_000;

/// Runs `edge` on `session` for workcell `cell` until `shutdown` resolves,
/// then stops the driver and returns it.
///
/// Subscribes to `keys::command(cell)` and `keys::estop(cell, robot)`,
/// ticks at `config.rate_hz` (missed ticks are skipped, never bunched), and
/// publishes `RobotState` on `keys::robot_state(cell, robot)` every tick
/// and, for a driver with a sim world, `WorldState` on `keys::world(cell)`.
/// Declares the liveliness token `keys::alive(cell, Robot, node_id)`.
///
/// Fails only on set-up (declarations) or if a driver call panics; every
/// bad message and every driver fault is handled and reported instead.
pub async fn run_node<D: EdgeDriver>(
    session: &zenoh::Session,
    cell: &CellId,
    config: &NodeConfig,
    driver: D,
    shutdown: impl Future<Output = ()>,
) -> Result<NodeExit<D>, RobotError> {
    config.validate()?;
    let period = config.tick_period()?;
    let edge = RobotEdge::new(driver, config.effective_safety())?;
    let clock = MonotonicClock::new();
    let intake = Arc::new(Intake::default());
    let transport = |e: zenoh::Error| RobotError::Transport(e.to_string());
    let session_error = |e: protocol::session::SessionError| RobotError::Transport(e.to_string());

    let (command_tx, mut command_rx) = mpsc::channel::<Received>(COMMAND_QUEUE);
    let command_key = keys::command(cell)?;
    let command_sub = {
        let (intake, faults) = (intake.clone(), intake.clone());
        let clock = clock.clone();
        let allowed = config.allowed_sender();
        let key = command_key.clone();
        // How late each command arrives, from its stamp and this machine's clock: the
        // deadline never rests on the planner's clock agreeing with this one.
        let planner_clock = std::sync::Mutex::new(protocol::clock::SenderClock::default());
        let warned_offset = std::sync::atomic::AtomicBool::new(false);
        subscribe_decoded::<protocol::VelocityCommand, _, _>(
            session,
            &command_key,
            move |msg, _| {
                // Both clocks read together, after decoding.
                let (now_wall_ns, now_edge_s) = (protocol::now_ns(), clock.now_s());
                if allowed.as_deref().is_some_and(|a| a != msg.header.sender.as_str()) {
                    tracing::warn!(%key, sender = %msg.header.sender, "command from a sender that is not the allowed planner");
                    intake.unauthorised.fetch_add(1, Ordering::Relaxed);
                    return;
                }
                let (lag, offset_ns) = {
                    let mut tracker = planner_clock.lock().unwrap_or_else(|p| p.into_inner());
                    (tracker.observe(msg.header.stamp_ns, now_wall_ns), tracker.offset_ns().unwrap_or(0))
                };
                if offset_ns.abs() > OFFSET_WARNING_NS && !warned_offset.swap(true, Ordering::Relaxed) {
                    tracing::warn!(
                        offset_ms = offset_ns / 1_000_000,
                        "this machine's clock minus the planner's (plus the link's latency) is {} ms: \
                         commands are timed from their arrival, so the arm is not affected, but \
                         logs and recordings of the two machines will not line up (set up chrony)",
                        offset_ns / 1_000_000
                    );
                }
                let transit_ns = i128::from(now_wall_ns) - i128::from(msg.header.stamp_ns);
                let lag_s = if transit_ns.abs() > STAMP_REFUSAL_NS {
                    tracing::warn!(%key, seq = msg.header.seq, "a command stamped {} s from this machine's clock: refused as expired", transit_ns / 1_000_000_000);
                    f64::MAX
                } else {
                    lag.as_secs_f64()
                };
                let command = governor_command(&msg, lag_s, now_edge_s);
                if command_tx.try_send(Received { received_s: now_edge_s, command }).is_err() {
                    intake.overflow.fetch_add(1, Ordering::Relaxed);
                    tracing::warn!(%key, "command queue full; command dropped");
                }
            },
            move |error| faults.count_fault(payload_fault(error)),
        )
        .await
        .map_err(session_error)?
    };

    let (estop_tx, mut estop_rx) = mpsc::channel::<StopRequest>(ESTOP_QUEUE);
    let estop_key = keys::estop(cell, &config.robot)?;
    let estop_sub = {
        let intake = intake.clone();
        subscribe_decoded::<protocol::EmergencyStop, _, _>(
            session,
            &estop_key,
            move |msg, _| {
                let engage = msg.engage;
                let request = StopRequest { engage, sender: msg.header.sender, reason: msg.reason };
                if estop_tx.try_send(request).is_err() && engage {
                    intake.engage_pending.store(true, Ordering::SeqCst);
                }
            },
            |_| {},
        )
        .await
        .map_err(session_error)?
    };

    let state_pub = protocol::session::publisher_for(session, keys::robot_state(cell, &config.robot)?, MessageKind::RobotState)
        .await
        .map_err(session_error)?;
    // Scripted occlusions, for a driver with a sim world only; only the allowed operator.
    let (occluder_tx, mut occluder_rx) = mpsc::channel::<Option<protocol::OccluderRect>>(OCCLUDER_QUEUE);
    let occluder_sub = if edge.driver().sim_world().is_some() {
        let occluder_key = keys::sim_occluder(cell)?;
        let key = occluder_key.clone();
        let allowed = config.allowed_operator.clone();
        let sub = subscribe_decoded::<protocol::SimOccluder, _, _>(
            session,
            &occluder_key,
            move |msg, _| {
                if allowed.as_ref().is_some_and(|a| *a != msg.header.sender) {
                    tracing::warn!(%key, sender = %msg.header.sender, "occluder from a sender that is not the allowed operator ignored");
                } else if occluder_tx.try_send(msg.occluder).is_err() {
                    tracing::warn!(%key, "occluder queue full; request dropped");
                }
            },
            |_| {},
        )
        .await
        .map_err(session_error)?;
        Some(sub)
    } else {
        None
    };
    let world_pub = protocol::session::publisher_for(session, keys::world(cell)?, MessageKind::WorldState)
        .await
        .map_err(session_error)?;
    // The states leave through their own task: no network put, however a link fails,
    // sits inside the control tick.
    let (outbox, outbox_rx) = mpsc::channel::<Outgoing>(OUTBOX_DEPTH);
    let sender = tokio::spawn(send_outgoing(outbox_rx, state_pub, world_pub));
    let token = session
        .liveliness()
        .declare_token(keys::alive(cell, Role::Robot, &config.node_id)?)
        .await
        .map_err(transport)?;

    tracing::info!(
        %cell, robot = %config.robot, node = %config.node_id, rate_hz = config.rate_hz,
        allowed_planner = ?config.allowed_sender(), "robot edge node running"
    );

    let mut ctx = Loop {
        edge: Some(edge),
        node_id: config.node_id.clone(),
        robot: config.robot.clone(),
        allowed_operator: config.allowed_operator.clone(),
        last_position_m: None,
        clamped_ticks: 0,
        ticks: 0,
        following: false,
        hold_cause: None,
        last_command_s: None,
        outbox_full: 0,
        outbox_stalled: false,
    };
    let mut interval = tokio::time::interval(period);
    interval.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    tokio::pin!(shutdown);

    let outcome: Result<(), RobotError> = async {
        loop {
            // Biased: shutdown first, then the tick (so that no flood on a
            // key can starve the control loop), then stops, then commands.
            tokio::select! {
                biased;
                () = &mut shutdown => return Ok(()),
                _ = interval.tick() => {
                    let now_s = clock.now_s();
                    if intake.engage_pending.swap(false, Ordering::SeqCst) {
                        ctx.engage("e-stop queue overflow").await?;
                    }
                    let edge = ctx.edge_mut()?;
                    intake.fold_into(edge);
                    let (status, world) = ctx.tick(now_s).await?;
                    ctx.publish(&status, world, &outbox);
                }
                Some(request) = estop_rx.recv() => ctx.handle_stop(request).await?,
                Some(occluder) = occluder_rx.recv() => {
                    ctx.edge_mut()?.driver_mut().set_sim_occluder(occluder.as_ref());
                }
                Some(first) = command_rx.recv() => {
                    let edge = ctx.edge_mut()?;
                    let mut next = Some(first);
                    let mut accepted_at = None;
                    // Drain what is queued now; the last accepted command wins.
                    while let Some(received) = next {
                        let floor = edge.governor().last_tick_s().unwrap_or(received.received_s);
                        let at = received.received_s.max(floor);
                        match edge.offer(at, &received.command) {
                            Ok(()) => accepted_at = Some(at),
                            Err(why) => tracing::debug!(seq = received.command.seq, %why, "command not accepted"),
                        }
                        next = command_rx.try_recv().ok();
                    }
                    if accepted_at.is_some() {
                        ctx.last_command_s = accepted_at;
                    }
                }
            }
        }
    }
    .await;

    // Whatever ended the loop, stop the robot before anything else.
    let stop_result = ctx.stop_driver().await;
    // Then let the last states out, unless the link is stalled.
    drop(outbox);
    if tokio::time::timeout(OUTBOX_FLUSH, sender).await.is_err() {
        tracing::warn!("the last robot states were not sent within {OUTBOX_FLUSH:?}");
    }
    if ctx.outbox_full > 0 {
        tracing::warn!(dropped = ctx.outbox_full, "robot and world states dropped because the link was stalled");
    }
    drop(token);
    if let Err(e) = command_sub.undeclare().await {
        tracing::debug!(error = %e, "undeclaring the command subscriber");
    }
    if let Err(e) = estop_sub.undeclare().await {
        tracing::debug!(error = %e, "undeclaring the e-stop subscriber");
    }
    if let Some(sub) = occluder_sub
        && let Err(e) = sub.undeclare().await
    {
        tracing::debug!(error = %e, "undeclaring the occluder subscriber");
    }
    outcome?;
    stop_result?;
    let edge = ctx.edge.take().ok_or_else(|| RobotError::Task("robot edge lost".into()))?;
    let counters = edge.governor().counters().clone();
    Ok(NodeExit {
        driver: edge.into_driver(),
        ticks: ctx.ticks,
        counters,
        queue_overflows: intake.overflow.load(Ordering::Relaxed),
    })
}

/// State of the tick loop. The edge is taken out while a blocking driver
/// call runs on the blocking pool, and put back after.
struct Loop<D: EdgeDriver> {
    edge: Option<RobotEdge<D>>,
    node_id: NodeId,
    robot: RobotId,
    allowed_operator: Option<NodeId>,
    last_position_m: Option<[f64; 3]>,
    clamped_ticks: u64,
    ticks: u64,
    /// Whether the last tick applied a command, for the log of holds and resumes.
    following: bool,
    /// Why the arm stopped following, from the events since it last followed.
    hold_cause: Option<&'static str>,
    /// Edge time of the newest accepted command.
    last_command_s: Option<f64>,
    /// Messages dropped because the sending task was behind, and whether it is now.
    outbox_full: u64,
    outbox_stalled: bool,
}

/// Ticks of states the sending task may be behind before states are dropped.
const OUTBOX_DEPTH: usize = 32;
/// How long the last states may take to leave at shutdown.
const OUTBOX_FLUSH: Duration = Duration::from_secs(1);

/// A message on its way out.
enum Outgoing {
    State(Vec<u8>),
    World(Vec<u8>),
}

/// Puts what the tick loop posts, in order, until the loop drops its sender.
async fn send_outgoing(mut outbox: mpsc::Receiver<Outgoing>, state_pub: zenoh::pubsub::Publisher<'static>, world_pub: zenoh::pubsub::Publisher<'static>) {
    while let Some(message) = outbox.recv().await {
        let (publisher, bytes, what) = match message {
            Outgoing::State(bytes) => (&state_pub, bytes, "robot state"),
            Outgoing::World(bytes) => (&world_pub, bytes, "world state"),
        };
        if let Err(error) = publisher.put(bytes).await {
            tracing::warn!(%error, "publishing the {what} failed");
        }
    }
}

impl<D: EdgeDriver> Loop<D> {
    fn edge_mut(&mut self) -> Result<&mut RobotEdge<D>, RobotError> {
        self.edge.as_mut().ok_or_else(|| RobotError::Task("robot edge lost".into()))
    }

    /// Runs `f` on the edge on the blocking pool.
    async fn blocking<R: Send + 'static>(
        &mut self,
        f: impl FnOnce(&mut RobotEdge<D>) -> R + Send + 'static,
    ) -> Result<R, RobotError> {
        let mut edge = self.edge.take().ok_or_else(|| RobotError::Task("robot edge lost".into()))?;
        let joined = tokio::task::spawn_blocking(move || {
            let r = f(&mut edge);
            (edge, r)
        })
        .await;
        match joined {
            Ok((edge, r)) => {
                self.edge = Some(edge);
                Ok(r)
            }
            // The edge (and its driver) went down with the panic; nothing
            // can be commanded any more. A UR controller stops on the lost
            // heartbeat.
            Err(e) => Err(RobotError::Task(e.to_string())),
        }
    }

    async fn tick(&mut self, now_s: f64) -> Result<(RobotStatus, Option<WorldParts>), RobotError> {
        self.blocking(move |edge| {
            let status = edge.tick(now_s, None);
            let world = edge.driver().sim_world().map(|(world, report)| WorldParts::of(world, report));
            (status, world)
        })
        .await
    }

    async fn engage(&mut self, reason: &str) -> Result<(), RobotError> {
        tracing::warn!(reason, "emergency stop engaged");
        if let Err(error) = self.blocking(|edge| edge.engage_estop()).await? {
            // The latch holds regardless; the next ticks keep calling stop().
            tracing::error!(%error, "driver stop failed while engaging the emergency stop");
        }
        Ok(())
    }

    async fn handle_stop(&mut self, request: StopRequest) -> Result<(), RobotError> {
        if request.engage {
            let reason = format!("{} (from {})", request.reason, request.sender);
            return self.engage(&reason).await;
        }
        if let Some(allowed) = &self.allowed_operator
            && *allowed != request.sender
        {
            tracing::warn!(sender = %request.sender, "emergency-stop release from a sender that is not the allowed operator ignored");
            return Ok(());
        }
        tracing::warn!(sender = %request.sender, reason = %request.reason, "emergency stop released");
        self.edge_mut()?.reset_estop();
        Ok(())
    }

    async fn stop_driver(&mut self) -> Result<(), RobotError> {
        if self.edge.is_none() {
            return Ok(());
        }
        match self.blocking(|edge| edge.driver_mut().stop()).await? {
            Ok(()) => Ok(()),
            Err(error) => {
                tracing::error!(%error, "driver stop at shutdown failed");
                Ok(())
            }
        }
    }

    fn publish(&mut self, status: &RobotStatus, world: Option<WorldParts>, outbox: &mpsc::Sender<Outgoing>) {
        self.ticks += 1;
        self.log_following(status);
        if status.events.iter().any(|e| is_clamp(*e)) {
            self.clamped_ticks += 1;
        }
        if let Some(fault) = &status.driver_fault {
            tracing::warn!(seq = status.seq, %fault, "tick with a driver fault: zero velocity");
        }
        if let Some(r) = status.position_m {
            self.last_position_m = Some([r.x, r.y, r.z]);
        }
        let wall_contact = world.as_ref().is_some_and(|w| w.workspace_violation);
        match self.robot_state(status, wall_contact) {
            Some(state) => match protocol::encode(&state) {
                Ok(bytes) => self.post(outbox, Outgoing::State(bytes)),
                Err(error) => tracing::error!(%error, "robot state not encodable"),
            },
            None => tracing::warn!(seq = status.seq, "no position measured yet; robot state not published"),
        }
        if let Some(parts) = world {
            match parts.message(status.seq, &self.node_id).map(|m| protocol::encode(&m)) {
                Ok(Ok(bytes)) => self.post(outbox, Outgoing::World(bytes)),
                Ok(Err(error)) => tracing::error!(%error, "world state not encodable"),
                Err(error) => tracing::error!(%error, "world snapshot not encodable"),
            }
        }
    }

    /// Hands a message to the sending task; a full outbox (the link stalled for
    /// `OUTBOX_DEPTH` ticks) drops it, counted, and is logged once per stall.
    fn post(&mut self, outbox: &mpsc::Sender<Outgoing>, message: Outgoing) {
        match outbox.try_send(message) {
            Ok(()) => self.outbox_stalled = false,
            Err(_) => {
                self.outbox_full += 1;
                if !self.outbox_stalled {
                    self.outbox_stalled = true;
                    tracing::warn!("the link is stalled: robot states are being dropped (the control tick goes on)");
                }
            }
        }
    }

    /// Logs when the arm stops following commands (none fresh: expired, watchdog, a cut
    /// link, a stopped planner) and when it follows them again; operators read the
    /// first line's age to see how soon after its last command the arm held still.
    fn log_following(&mut self, status: &RobotStatus) {
        for event in &status.events {
            match event {
                SafetyEvent::WatchdogTrip => self.hold_cause = Some("watchdog"),
                SafetyEvent::Expired => self.hold_cause = Some("expired"),
                SafetyEvent::EStopEngaged => self.hold_cause = Some("estop"),
                _ => {}
            }
        }
        let following = status.applied_command_seq.is_some();
        if following == self.following {
            return;
        }
        self.following = following;
        let since_last_command_s = self.last_command_s.map(|t| status.time_s - t);
        let [x_m, y_m, z_m] = status.position_m.map_or([f64::NAN; 3], |r| [r.x, r.y, r.z]);
        if following {
            tracing::info!(seq = status.seq, command = ?status.applied_command_seq, x_m, y_m, z_m, "following commands again");
        } else {
            // What ended the last command: its validity ran out, the watchdog found no
            // newer one in time, or an e-stop (none of these: the driver failed).
            let cause = self.hold_cause.take().unwrap_or(if status.driver_fault.is_some() { "driver" } else { "none" });
            tracing::info!(
                seq = status.seq,
                since_last_command_s = since_last_command_s.unwrap_or(f64::NAN),
                speed_mps = status.velocity_mps.norm(),
                %cause,
                x_m,
                y_m,
                z_m,
                "no fresh command: holding still"
            );
        }
        if following {
            self.hold_cause = None;
        }
    }

    /// The wire message of one status. A tick whose position could not be
    /// read reports the last measured one (its mode says the driver failed);
    /// before the first measurement there is nothing true to report.
    fn robot_state(&self, status: &RobotStatus, wall_contact: bool) -> Option<protocol::RobotState> {
        let position_m = self.last_position_m?;
        let v = status.velocity_mps;
        Some(protocol::RobotState {
            header: Header::new(MessageKind::RobotState, status.seq, self.node_id.clone()),
            robot: self.robot.clone(),
            mode: protocol_mode(status),
            position_m,
            applied_velocity_mps: [v.x, v.y, v.z],
            last_command_seq: status.applied_command_seq,
            safety: protocol_counters(&status.counters, self.clamped_ticks),
            events: protocol_events(&status.events, wall_contact),
        })
    }
}

/// What the world message needs from the world, copied out on the blocking
/// pool right after the step.
#[derive(Debug)]
struct WorldParts {
    object: protocol::SimObject,
    sim_time_s: f64,
    snapshot: shapeservo_sim::WorldSnapshot,
    workspace_violation: bool,
}

impl WorldParts {
    fn of(world: &World, report: Option<&StepReport>) -> Self {
        let object = match world.kind() {
            ObjectKind::Cable => protocol::SimObject::Cable,
            ObjectKind::Loop => protocol::SimObject::Loop,
            ObjectKind::Sheet => protocol::SimObject::Sheet,
            ObjectKind::Plate => protocol::SimObject::Plate,
        };
        Self {
            object,
            sim_time_s: world.time_s(),
            snapshot: world.snapshot(),
            workspace_violation: report.is_some_and(|r| r.workspace_violation.is_some()),
        }
    }

    fn message(self, seq: u64, sender: &NodeId) -> Result<protocol::WorldState, RobotError> {
        let bytes = postcard::to_stdvec(&self.snapshot)
            .map_err(|e| RobotError::Encode(protocol::EncodeError::Serialize(e.to_string())))?;
        let g = self.snapshot.gripper_m;
        Ok(protocol::WorldState {
            header: Header::new(MessageKind::WorldState, seq, sender.clone()),
            object: self.object,
            sim_time_s: self.sim_time_s,
            snapshot: bytes,
            gripper_m: [g.x, g.y, g.z],
            nodes: self.snapshot.nodes_m.iter().map(|p| [p.x, p.y, p.z]).collect(),
            workspace_violation: self.workspace_violation,
        })
    }
}
