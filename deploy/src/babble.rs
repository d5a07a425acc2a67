//! `shapeservo babble`: exploration on the arm, through the robot edge's governor,
//! recorded to MCAP for `shapeservo train --data`.
//!
//! It takes the planner's place (stop the planner first): on every robot state it sends
//! the next velocity of the sim's babbling walk ([`shapeservo_sim::BabbleWalk`]: eq.
//! (38)'s limit on every axis, each axis's velocity an AR(1) process with persistence
//! 0.8), turned back before the edge of a box around the start, each command valid for
//! two ticks, so a babbler that dies stops the arm. Every message of the cell is
//! recorded meanwhile.

use std::path::Path;
use std::time::Duration;

use anyhow::Context;
use nalgebra::Vector3;
use shapeservo_protocol::{CellId, Header, MessageKind, NodeId, RobotId, RobotState, VelocityCommand, decode, encode, keys, now_ns};
use shapeservo_sim::BabbleWalk;

use crate::record::{RecordOptions, RecordSummary, record};

/// How the arm explores.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BabbleOptions {
    /// The most each axis moves per second (m/s); the paper's 0.01.
    pub speed_mps: f64,
    /// Half the side of the box around the start position the arm stays in (m).
    pub half_width_m: f64,
    /// How much of its velocity an axis keeps from one tick to the next.
    pub persistence: f64,
    /// How long it explores.
    pub duration: Duration,
    /// The random walk's seed.
    pub seed: u64,
}

impl BabbleOptions {
    /// Checks the options.
    pub fn validate(&self) -> anyhow::Result<()> {
        anyhow::ensure!(self.speed_mps.is_finite() && self.speed_mps > 0.0 && self.speed_mps <= 0.05, "--speed-mps {} must be in (0, 0.05]", self.speed_mps);
        anyhow::ensure!(self.half_width_m.is_finite() && self.half_width_m > 0.0, "--half-width-m {} must be positive", self.half_width_m);
        anyhow::ensure!((0.0..1.0).contains(&self.persistence), "the persistence {} must be in [0, 1)", self.persistence);
        Ok(())
    }
}

/// The sim's babbling walk, kept inside a box around the first position it is given.
#[derive(Debug, Clone)]
pub struct Explorer {
    walk: BabbleWalk,
    half_width_m: f64,
    centre: Option<Vector3<f64>>,
}

impl Explorer {
    pub fn new(options: BabbleOptions) -> Self {
        Self {
            walk: BabbleWalk::new(options.speed_mps, options.persistence, options.seed),
            half_width_m: options.half_width_m,
            centre: None,
        }
    }

    /// The velocity to command from `position` for the next `period_s`: each axis
    /// within ±speed, turned back when it would leave the box around the first position.
    pub fn next(&mut self, position: Vector3<f64>, period_s: f64) -> Vector3<f64> {
        let centre = *self.centre.get_or_insert(position);
        let half = Vector3::repeat(self.half_width_m);
        self.walk.next(&position, &(centre - half), &(centre + half), period_s)
    }
}

/// What a babbling run did.
#[derive(Debug, Clone, serde::Serialize)]
pub struct BabbleSummary {
    /// Commands sent (the closing "stop" included).
    pub commands: u64,
    /// Robot states received.
    pub robot_states: u64,
    /// The farthest the arm got from its start, per axis (m).
    pub reach_m: [f64; 3],
    /// The recording.
    pub recording: RecordSummary,
}

/// Explores for `options.duration` (or until `stop` resolves) from the first state of
/// `robot`, commanding as `sender`, and records the cell to `out`. Either way it ends by
/// commanding "stop" and finishing the file.
pub async fn babble(
    session: &zenoh::Session,
    cell: &CellId,
    robot: &RobotId,
    sender: &NodeId,
    options: BabbleOptions,
    out: &Path,
    stop: impl std::future::Future<Output = ()>,
) -> anyhow::Result<BabbleSummary> {
    options.validate()?;
    let planners = live_planners(session, cell).await?;
    anyhow::ensure!(
        planners.is_empty(),
        "a planner is live in cell {cell} ({}): stop it first, babbling takes its place",
        planners.join(", ")
    );
    let (stop_tx, stop_rx) = tokio::sync::oneshot::channel::<()>();
    let recording = {
        let (session, cell, out) = (session.clone(), cell.clone(), out.to_path_buf());
        tokio::spawn(async move {
            record(&session, Some(&cell), &out, None, RecordOptions::default(), async {
                let _ = stop_rx.await;
            })
            .await
        })
    };
    let result = explore(session, cell, robot, sender, options, stop).await;
    let _ = stop_tx.send(());
    let recording = recording.await.context("the recorder stopped")??;
    let (commands, robot_states, reach_m) = result?;
    Ok(BabbleSummary { commands, robot_states, reach_m, recording })
}

/// The planners whose liveliness token is up in `cell`.
async fn live_planners(session: &zenoh::Session, cell: &CellId) -> anyhow::Result<Vec<String>> {
    let replies = session
        .liveliness()
        .get(keys::alive_role(cell, keys::Role::Planner)?)
        .await
        .map_err(|e| anyhow::anyhow!("cannot ask for the live planners: {e}"))?;
    let mut planners = Vec::new();
    // The query ends when every router and peer has answered (its default timeout bounds it).
    while let Ok(reply) = replies.recv_async().await {
        if let Ok(sample) = reply.result() {
            planners.push(sample.key_expr().as_str().rsplit('/').next().unwrap_or_default().to_owned());
        }
    }
    Ok(planners)
}

async fn explore(
    session: &zenoh::Session,
    cell: &CellId,
    robot: &RobotId,
    sender: &NodeId,
    options: BabbleOptions,
    stop: impl std::future::Future<Output = ()>,
) -> anyhow::Result<(u64, u64, [f64; 3])> {
    tokio::pin!(stop);
    let state_key = keys::robot_state(cell, robot)?;
    let states = session.declare_subscriber(&state_key).await.map_err(|e| anyhow::anyhow!("subscribing to {state_key}: {e}"))?;
    let publisher = shapeservo_protocol::session::publisher_for(session, keys::command(cell)?, MessageKind::VelocityCommand).await?;
    let mut explorer = Explorer::new(options);
    let (mut seq, mut received) = (0u64, 0u64);
    let mut start: Option<Vector3<f64>> = None;
    let mut reach = [0.0f64; 3];
    let mut last_stamp: Option<u64> = None;
    let deadline = tokio::time::Instant::now() + options.duration;
    let command = |seq: u64, u: Vector3<f64>, answers: u64, period_s: f64| -> anyhow::Result<Vec<u8>> {
        let msg = VelocityCommand {
            header: Header::new(MessageKind::VelocityCommand, seq, sender.clone()),
            velocity_mps: u.iter().copied().collect(),
            // Two ticks: a babbler that stops sending stops the arm.
            valid_until_ns: now_ns() + (2.0 * period_s * 1e9) as u64,
            observation_seq: answers,
        };
        Ok(encode(&msg)?)
    };
    let mut period_s = 0.1;
    while tokio::time::Instant::now() < deadline {
        let wait = if start.is_none() { Duration::from_secs(10) } else { Duration::from_secs(2) };
        let sample = tokio::select! {
            got = tokio::time::timeout(wait, states.recv_async()) => got
                .with_context(|| format!("no robot state on {state_key} for {} s: is the robot edge running?", wait.as_secs()))?
                .map_err(|e| anyhow::anyhow!("the subscription to {state_key} ended: {e}"))?,
            _ = &mut stop => break,
        };
        let Ok(state) = decode::<RobotState>(&sample.payload().to_bytes()) else {
            tracing::warn!(key = %state_key, "an undecodable robot state: skipped");
            continue;
        };
        received += 1;
        if let Some(previous) = last_stamp.replace(state.header.stamp_ns) {
            let dt = state.header.stamp_ns.saturating_sub(previous) as f64 * 1e-9;
            if dt > 0.0 && dt < 1.0 {
                period_s = dt;
            }
        }
        let position = Vector3::from(state.position_m);
        let origin = *start.get_or_insert(position);
        for (r, d) in reach.iter_mut().zip((position - origin).iter()) {
            *r = r.max(d.abs());
        }
        let u = explorer.next(position, period_s);
        publisher.put(command(seq, u, state.header.seq, period_s)?).await.map_err(|e| anyhow::anyhow!("sending a command: {e}"))?;
        seq += 1;
    }
    publisher.put(command(seq, Vector3::zeros(), 0, period_s)?).await.map_err(|e| anyhow::anyhow!("sending the stop: {e}"))?;
    Ok((seq + 1, received, reach))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_walk_stays_within_the_speed_and_the_box_and_moves_every_axis() {
        let options = BabbleOptions { speed_mps: 0.01, half_width_m: 0.02, persistence: 0.8, duration: Duration::ZERO, seed: 3 };
        let mut explorer = Explorer::new(options);
        let start = Vector3::new(0.4, 0.0, 0.3);
        let mut r = start;
        let mut reach = Vector3::<f64>::zeros();
        for _ in 0..5000 {
            let u = explorer.next(r, 0.1);
            assert!(u.amax() <= 0.01 + 1e-15, "{u}");
            r += u * 0.1;
            assert!((r - start).amax() <= 0.02 + 1e-12, "{r} left the box");
            reach = reach.sup(&(r - start).abs());
        }
        assert!(reach.min() > 0.015, "an axis barely moved: {reach}");
        assert!(BabbleOptions { speed_mps: 0.5, ..options }.validate().is_err());
    }
}
