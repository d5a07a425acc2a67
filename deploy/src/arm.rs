//! Commanding the arm in the planner's place, for the tools that move it themselves
//! (`shapeservo babble`, `shapeservo calibrate hand-eye`): every command goes to the robot
//! edge's governor on the planner's command key, one per robot state, each valid for two
//! ticks, so a tool that dies stops the arm.

use std::collections::VecDeque;
use std::time::Duration;

use anyhow::Context;
use nalgebra::Vector3;
use shapeservo_protocol::{CellId, Header, MessageKind, NodeId, RobotId, RobotState, VelocityCommand, decode, encode, keys, now_ns};

/// The nodes of `role` whose liveliness token is up in `cell`.
pub async fn live_nodes(session: &zenoh::Session, cell: &CellId, role: keys::Role) -> anyhow::Result<Vec<String>> {
    let replies = session
        .liveliness()
        .get(keys::alive_role(cell, role)?)
        .await
        .map_err(|e| anyhow::anyhow!("cannot ask for the live {} nodes: {e}", role.as_str()))?;
    let mut planners = Vec::new();
    // The query ends when every router and peer has answered (its default timeout bounds it).
    while let Ok(reply) = replies.recv_async().await {
        if let Ok(sample) = reply.result() {
            planners.push(sample.key_expr().as_str().rsplit('/').next().unwrap_or_default().to_owned());
        }
    }
    Ok(planners)
}

/// Refuses when a planner's liveliness token is up in `cell`, saying what the tool would
/// do in its place.
pub async fn ensure_no_planner(session: &zenoh::Session, cell: &CellId, doing: &str) -> anyhow::Result<()> {
    let planners = live_nodes(session, cell, keys::Role::Planner).await?;
    anyhow::ensure!(planners.is_empty(), "a planner is live in cell {cell} ({}): stop it first, {doing} in its place", planners.join(", "));
    Ok(())
}

/// A robot state as the tools use it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ArmState {
    pub position_m: Vector3<f64>,
    /// The state's seq, which a command answers.
    pub seq: u64,
}

/// The robot's states and the tool's commands.
#[derive(Debug)]
pub struct Arm {
    key: zenoh::key_expr::OwnedKeyExpr,
    states: zenoh::pubsub::Subscriber<zenoh::handlers::FifoChannelHandler<zenoh::sample::Sample>>,
    publisher: zenoh::pubsub::Publisher<'static>,
    sender: NodeId,
    seq: u64,
    received: u64,
    /// The robot edge's tick, from its states' stamps (its own clock).
    period_s: f64,
    last_stamp: Option<u64>,
    recent: VecDeque<Vector3<f64>>,
    /// How many of the latest positions [`Arm::recent`] keeps.
    window: usize,
}

impl Arm {
    /// Subscribes to `robot`'s states and declares the command publisher, commanding as
    /// `sender` (the robot edge's `allowed_planner`). Keeps the last `window` positions.
    pub async fn new(session: &zenoh::Session, cell: &CellId, robot: &RobotId, sender: &NodeId, window: usize) -> anyhow::Result<Self> {
        let key = keys::robot_state(cell, robot)?;
        let states = session.declare_subscriber(&key).await.map_err(|e| anyhow::anyhow!("subscribing to {key}: {e}"))?;
        let publisher = shapeservo_protocol::session::publisher_for(session, keys::command(cell)?, MessageKind::VelocityCommand).await?;
        Ok(Self {
            key,
            states,
            publisher,
            sender: sender.clone(),
            seq: 0,
            received: 0,
            period_s: 0.1,
            last_stamp: None,
            recent: VecDeque::with_capacity(window + 1),
            window: window.max(1),
        })
    }

    /// The next robot state; `Ok(None)` for one that does not decode (logged, skipped).
    /// Fails when none comes for `wait`.
    pub async fn next(&mut self, wait: Duration) -> anyhow::Result<Option<ArmState>> {
        let sample = tokio::time::timeout(wait, self.states.recv_async())
            .await
            .with_context(|| format!("no robot state on {} for {} s: is the robot edge running?", self.key, wait.as_secs_f64()))?
            .map_err(|e| anyhow::anyhow!("the subscription to {} ended: {e}", self.key))?;
        let state = match decode::<RobotState>(&sample.payload().to_bytes()) {
            Ok(state) => state,
            Err(error) => {
                tracing::warn!(key = %self.key, %error, "an undecodable robot state: skipped");
                return Ok(None);
            }
        };
        self.received += 1;
        if let Some(previous) = self.last_stamp.replace(state.header.stamp_ns) {
            let dt = state.header.stamp_ns.saturating_sub(previous) as f64 * 1e-9;
            if dt > 0.0 && dt < 1.0 {
                self.period_s = dt;
            }
        }
        let position_m = Vector3::from(state.position_m);
        self.recent.push_back(position_m);
        if self.recent.len() > self.window {
            self.recent.pop_front();
        }
        Ok(Some(ArmState { position_m, seq: state.header.seq }))
    }

    /// Commands `velocity` for the next two ticks, in answer to the state `answers`.
    pub async fn command(&mut self, velocity: Vector3<f64>, answers: u64) -> anyhow::Result<()> {
        let msg = VelocityCommand {
            header: Header::new(MessageKind::VelocityCommand, self.seq, self.sender.clone()),
            velocity_mps: velocity.iter().copied().collect(),
            // Two ticks: a tool that stops sending stops the arm.
            valid_until_ns: now_ns() + (2.0 * self.period_s * 1e9) as u64,
            observation_seq: answers,
        };
        self.publisher.put(encode(&msg)?).await.map_err(|e| anyhow::anyhow!("sending a command: {e}"))?;
        self.seq += 1;
        Ok(())
    }

    /// The robot edge's tick (s), as its states' stamps show it; 0.1 s until two have come.
    pub fn period_s(&self) -> f64 {
        self.period_s
    }

    /// Commands sent.
    pub fn commands(&self) -> u64 {
        self.seq
    }

    /// Robot states received.
    pub fn received(&self) -> u64 {
        self.received
    }

    /// The latest positions, oldest first (at most the window).
    pub fn recent(&self) -> &VecDeque<Vector3<f64>> {
        &self.recent
    }

    /// Forgets the positions kept so far.
    pub fn forget(&mut self) {
        self.recent.clear();
    }

    /// Whether the window is full and all its positions lie within `tolerance_m` of the first.
    pub fn at_rest(&self, tolerance_m: f64) -> bool {
        self.recent.len() == self.window && self.recent.iter().all(|p| (p - self.recent[0]).norm() <= tolerance_m)
    }
}
