//! The planner node: [`ControlCore`](crate::ControlCore) on Zenoh.
//!
//! Subscribers decode what arrives into an [`Inbox`]; a tokio interval at
//! `planner.control.period_s` takes it out, runs [`NodeController::tick`]
//! and publishes the command and the status. Every tick publishes a command,
//! zero velocity whenever the planner holds. This module is the only one
//! that touches the transport; the math modules never import zenoh.

pub mod config;
pub mod controller;
pub mod runlog;

use std::future::Future;
use std::sync::{Arc, Mutex, MutexGuard};
use std::time::Duration;

use shapeservo_protocol as protocol;
use shapeservo_protocol::keys::{self, Role};
use shapeservo_protocol::session::publisher_for;
use shapeservo_protocol::{CellId, MessageKind, NodeId};
use zenoh::Session;
use zenoh::sample::SampleKind;

pub use config::NodeConfig;
pub use controller::{
    EpochClock, HoldReason, Inbox, InboxCounters, NodeController, NodeCounters, NodeTick,
    ReceivedObservation, ReceivedRobotState, RunLogRecord, TickInbox,
};
pub use runlog::RunLog;

use crate::control::Clock;
use crate::error::PlannerError;

fn transport(e: impl std::fmt::Display) -> PlannerError {
    PlannerError::Transport(e.to_string())
}

/// Locks the inbox. A callback that panicked while holding the lock leaves
/// plain data behind, still safe to read, so a poisoned lock is recovered.
fn lock(inbox: &Mutex<Inbox>) -> MutexGuard<'_, Inbox> {
    inbox.lock().unwrap_or_else(|poisoned| poisoned.into_inner())
}

/// What the node did, returned when it stops.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct NodeSummary {
    /// The node's counters.
    pub node: NodeCounters,
    /// The receive counters.
    pub inbox: InboxCounters,
}

/// Runs the planner on `session` for `cell` until `shutdown` resolves.
///
/// Keys and QoS follow protocol/README.md: it subscribes to the cell's
/// observations, robot states and target, every predictor's active model,
/// and the cell's predictor liveliness tokens (with history, so tokens
/// declared before the node started count); it publishes the command
/// (reliable, drop, `RealTime`, express) and the status (best effort,
/// drop, `Data`) once per tick, and declares its own liveliness token.
pub async fn run_node<C>(
    session: &Session,
    cell: &CellId,
    node_id: &NodeId,
    config: NodeConfig,
    clock: C,
    mut run_log: Option<RunLog>,
    shutdown: impl Future<Output = ()>,
) -> Result<NodeSummary, PlannerError>
where
    C: Clock + Clone + Sync + 'static,
{
    let mut controller = NodeController::new(config, node_id.clone(), clock.clone())?;
    let period = Duration::from_secs_f64(controller.period_s());
    let inbox = Arc::new(Mutex::new(Inbox::new()));
    let key_error = |e: keys::KeyError| transport(e);

    let observation_sub = {
        let inbox = inbox.clone();
        let clock = clock.clone();
        session
            .declare_subscriber(keys::observations(cell).map_err(key_error)?)
            .callback(move |sample| {
                let bytes = sample.payload().to_bytes();
                let now = clock.now();
                lock(&inbox).on_observation(sample.key_expr().as_str(), &bytes, now);
            })
            .await
            .map_err(transport)?
    };
    let robot_sub = {
        let inbox = inbox.clone();
        let clock = clock.clone();
        session
            .declare_subscriber(keys::robot_states(cell).map_err(key_error)?)
            .callback(move |sample| {
                let bytes = sample.payload().to_bytes();
                let now = clock.now();
                lock(&inbox).on_robot_state(sample.key_expr().as_str(), &bytes, now);
            })
            .await
            .map_err(transport)?
    };
    let target_sub = {
        let inbox = inbox.clone();
        session
            .declare_subscriber(keys::target(cell).map_err(key_error)?)
            .callback(move |sample| {
                let bytes = sample.payload().to_bytes();
                lock(&inbox).on_target(sample.key_expr().as_str(), &bytes);
            })
            .await
            .map_err(transport)?
    };
    let model_sub = {
        let inbox = inbox.clone();
        session
            .declare_subscriber(keys::model_active_all().map_err(key_error)?)
            .callback(move |sample| {
                let bytes = sample.payload().to_bytes();
                lock(&inbox).on_active_model(sample.key_expr().as_str(), &bytes);
            })
            .await
            .map_err(transport)?
    };
    let predictor_sub = {
        let inbox = inbox.clone();
        session
            .liveliness()
            .declare_subscriber(keys::alive_role(cell, Role::Predictor).map_err(key_error)?)
            .history(true)
            .callback(move |sample| {
                let alive = sample.kind() == SampleKind::Put;
                lock(&inbox).on_predictor_token(sample.key_expr().as_str(), alive);
            })
            .await
            .map_err(transport)?
    };

    let command_pub =
        publisher_for(session, keys::command(cell).map_err(key_error)?, MessageKind::VelocityCommand).await.map_err(transport)?;
    let status_pub =
        publisher_for(session, keys::planner_status(cell).map_err(key_error)?, MessageKind::PlannerStatus).await.map_err(transport)?;
    let token = session
        .liveliness()
        .declare_token(keys::alive(cell, Role::Planner, node_id).map_err(key_error)?)
        .await
        .map_err(transport)?;

    tracing::info!(
        %cell, node = %node_id, period_s = period.as_secs_f64(),
        run_log = ?run_log.as_ref().map(|l| l.path().to_path_buf()),
        "planner node running"
    );

    let mut interval = tokio::time::interval(period);
    interval.set_missed_tick_behavior(tokio::time::MissedTickBehavior::Skip);
    tokio::pin!(shutdown);
    loop {
        tokio::select! {
            biased;
            () = &mut shutdown => break,
            _ = interval.tick() => {
                let taken = lock(&inbox).take();
                let tick = controller.tick(taken);
                // The command first: it is the one with a deadline.
                publish(&mut controller, &command_pub, &tick.command, tick.command.header.seq).await;
                publish(&mut controller, &status_pub, &tick.status, tick.status.header.seq).await;
                if let Some(log) = run_log.as_mut()
                    && let Err(error) = log.write(&tick.record)
                {
                    controller.count_run_log_error();
                    tracing::warn!(%error, "run log write failed; continuing");
                }
            }
        }
    }

    if let Some(log) = run_log.as_mut()
        && let Err(error) = log.flush()
    {
        tracing::warn!(%error, "run log flush failed");
    }
    if let Err(e) = token.undeclare().await {
        tracing::debug!(error = %e, "undeclaring the liveliness token");
    }
    for (name, result) in [
        ("observations", observation_sub.undeclare().await),
        ("robot states", robot_sub.undeclare().await),
        ("target", target_sub.undeclare().await),
        ("active model", model_sub.undeclare().await),
        ("predictor liveliness", predictor_sub.undeclare().await),
    ] {
        if let Err(e) = result {
            tracing::debug!(error = %e, subscriber = name, "undeclaring a subscriber");
        }
    }
    let inbox = lock(&inbox).take().counters;
    Ok(NodeSummary {
        node: controller.counters(),
        inbox,
    })
}

/// Encodes and puts one message; failures are logged and counted, never
/// fatal, because the next tick must still go out.
async fn publish<M: protocol::Message, C: Clock + Clone>(
    controller: &mut NodeController<C>,
    publisher: &zenoh::pubsub::Publisher<'_>,
    message: &M,
    seq: u64,
) {
    let bytes = match protocol::encode(message) {
        Ok(bytes) => bytes,
        Err(error) => {
            controller.count_publish_error();
            tracing::error!(%error, seq, kind = ?M::KIND, "cannot encode; not sent");
            return;
        }
    };
    if let Err(error) = publisher.put(bytes).await {
        controller.count_publish_error();
        tracing::warn!(%error, seq, kind = ?M::KIND, "put failed");
    }
}
