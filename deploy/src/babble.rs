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
use shapeservo_protocol::{CellId, NodeId, RobotId};
use shapeservo_sim::BabbleWalk;

use crate::arm::{Arm, ensure_no_planner};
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
    ensure_no_planner(session, cell, "babbling explores").await?;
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

async fn explore(
    session: &zenoh::Session,
    cell: &CellId,
    robot: &RobotId,
    sender: &NodeId,
    options: BabbleOptions,
    stop: impl std::future::Future<Output = ()>,
) -> anyhow::Result<(u64, u64, [f64; 3])> {
    tokio::pin!(stop);
    let mut arm = Arm::new(session, cell, robot, sender, 1).await?;
    let mut explorer = Explorer::new(options);
    let mut start: Option<Vector3<f64>> = None;
    let mut reach = [0.0f64; 3];
    let deadline = tokio::time::Instant::now() + options.duration;
    while tokio::time::Instant::now() < deadline {
        let wait = if start.is_none() { Duration::from_secs(10) } else { Duration::from_secs(2) };
        let state = tokio::select! {
            state = arm.next(wait) => state?,
            _ = &mut stop => break,
        };
        let Some(state) = state else { continue };
        let origin = *start.get_or_insert(state.position_m);
        for (r, d) in reach.iter_mut().zip((state.position_m - origin).iter()) {
            *r = r.max(d.abs());
        }
        let u = explorer.next(state.position_m, arm.period_s());
        arm.command(u, state.seq).await?;
    }
    arm.command(Vector3::zeros(), 0).await.context("sending the stop")?;
    Ok((arm.commands(), arm.received(), reach))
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
