//! `shapeservo calibrate hand-eye`: the camera's pose in the robot base frame from pairs
//! of (gripper position in the base frame, marker position in the camera frame), written
//! as the pose file `record` and `foxglove` take (`--camera-pose`).

use std::path::Path;

use anyhow::Context;
use nalgebra::Point3;
use shapeservo_edge_camera::calibration::{HandEye, solve_hand_eye};

use crate::record::foxglove::CameraInBase;

/// One calibration pose.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Pair {
    /// The gripper (marker centre) in the base frame, m: the robot state's `position_m`.
    pub base_m: [f64; 3],
    /// The marker centre in the camera frame, m.
    pub camera_m: [f64; 3],
}

/// Reads pairs from a JSON file (`[{"base_m": [...], "camera_m": [...]}, ...]`) and solves.
pub fn from_file(path: &Path) -> anyhow::Result<(HandEye, CameraInBase)> {
    let text = std::fs::read_to_string(path).with_context(|| format!("cannot read {}", path.display()))?;
    let pairs: Vec<Pair> = serde_json::from_str(&text).with_context(|| format!("{} is not a list of calibration pairs", path.display()))?;
    solve(&pairs)
}

/// Solves for the camera's pose and gives it as a pose file's contents.
pub fn solve(pairs: &[Pair]) -> anyhow::Result<(HandEye, CameraInBase)> {
    let points: Vec<(Point3<f64>, Point3<f64>)> =
        pairs.iter().map(|p| (Point3::from(p.base_m), Point3::from(p.camera_m))).collect();
    let fit = solve_hand_eye(&points)?;
    let pose = CameraInBase::from_camera_from_base(&fit.base_from_camera.inverse());
    pose.validate()?;
    Ok((fit, pose))
}

/// How `hand-eye` moves the arm and looks at the marker.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HandEyeOptions {
    /// Half the side of the box of poses around the arm's start position (m).
    pub half_width_m: f64,
    /// Poses per axis: `grid`³ poses on the box (2: its corners; 3 adds the midpoints).
    pub grid: usize,
    /// Frames the marker is located in at each pose (their median is taken).
    pub frames: u32,
    /// The most each axis moves per second (within the governor's own limit).
    pub speed_mps: f64,
    /// The arm is at rest when its last `REST_STATES` positions lie within this (m).
    pub rest_m: f64,
    /// How long one pose may take to reach before the arm is taken where it stopped.
    pub pose_timeout: std::time::Duration,
}

impl Default for HandEyeOptions {
    fn default() -> Self {
        Self { half_width_m: 0.05, grid: 3, frames: 5, speed_mps: 0.01, rest_m: 2e-4, pose_timeout: std::time::Duration::from_secs(30) }
    }
}

impl HandEyeOptions {
    pub fn validate(&self) -> anyhow::Result<()> {
        anyhow::ensure!(self.half_width_m.is_finite() && self.half_width_m >= 0.01 && self.half_width_m <= 0.5, "--half-width-m {} must be in [0.01, 0.5]", self.half_width_m);
        anyhow::ensure!((2..=5).contains(&self.grid), "--grid {} must be 2 to 5", self.grid);
        anyhow::ensure!((1..=100).contains(&self.frames), "--frames {} must be 1 to 100", self.frames);
        anyhow::ensure!(self.speed_mps.is_finite() && self.speed_mps > 0.0 && self.speed_mps <= 0.1, "--speed-mps {} must be in (0, 0.1]", self.speed_mps);
        anyhow::ensure!(self.rest_m.is_finite() && self.rest_m > 0.0, "the rest tolerance {} must be positive", self.rest_m);
        Ok(())
    }

    /// The poses, offsets from the start position, in an order that moves one axis at a
    /// time between neighbours (a serpentine through the grid).
    pub fn offsets(&self) -> Vec<nalgebra::Vector3<f64>> {
        let g = self.grid;
        let at = |i: usize| -self.half_width_m + 2.0 * self.half_width_m * i as f64 / (g - 1) as f64;
        let mut out = Vec::with_capacity(g * g * g);
        for k in 0..g {
            for j0 in 0..g {
                let j = if k.is_multiple_of(2) { j0 } else { g - 1 - j0 };
                for i0 in 0..g {
                    let i = if (k * g + j0).is_multiple_of(2) { i0 } else { g - 1 - i0 };
                    out.push(nalgebra::Vector3::new(at(i), at(j), at(k)));
                }
            }
        }
        out
    }
}

/// Robot states looked at to tell that the arm is at rest.
const REST_STATES: usize = 5;
/// A pose is reached when every axis is within this of it (m). The pair takes the arm's
/// position as it is, so the pose only needs to be near.
const REACHED_M: f64 = 1e-3;
/// The approach slows down over this last stretch of time (s).
const APPROACH_S: f64 = 0.5;

/// Moves the arm through the robot edge's governor to the poses of `options` around where
/// it starts, asks `camera`'s edge for the marker at each once the arm is at rest, and
/// solves the camera's pose. Takes the planner's place: refused while a planner is live.
/// Returns the pairs (for the record), the fit and the pose file. Ends with the arm back at
/// its start and a "stop" command.
pub async fn hand_eye(
    session: &zenoh::Session,
    cell: &shapeservo_protocol::CellId,
    robot: &shapeservo_protocol::RobotId,
    camera: &shapeservo_protocol::CameraId,
    sender: &shapeservo_protocol::NodeId,
    options: HandEyeOptions,
) -> anyhow::Result<(Vec<Pair>, HandEye, CameraInBase)> {
    options.validate()?;
    crate::arm::ensure_no_planner(session, cell, "calibration moves the arm").await?;
    // The camera edge declares its marker queryable before its liveliness token, so once
    // the token is seen the queryable is known too.
    anyhow::ensure!(
        !crate::arm::live_nodes(session, cell, shapeservo_protocol::keys::Role::Camera).await?.is_empty(),
        "no camera edge is live in cell {cell}: start it (with a marker colour in its config) first"
    );
    let marker_key = shapeservo_protocol::keys::marker(cell, camera)?;
    let mut arm = crate::arm::Arm::new(session, cell, robot, sender, REST_STATES).await?;
    let first_wait = std::time::Duration::from_secs(10);
    let start = loop {
        if let Some(state) = arm.next(first_wait).await? {
            break state.position_m;
        }
    };
    let targets: Vec<nalgebra::Vector3<f64>> = options.offsets().into_iter().map(|o| start + o).collect();
    let mut pairs = Vec::with_capacity(targets.len());
    let outcome: anyhow::Result<()> = async {
        for (index, target) in targets.iter().enumerate() {
            move_to(&mut arm, target, &options).await.with_context(|| format!("pose {index}"))?;
            let pair = look(session, &mut arm, &marker_key, &options).await.with_context(|| format!("pose {index}"))?;
            tracing::info!(pose = index, base_m = ?pair.base_m, camera_m = ?pair.camera_m, "marker located");
            pairs.push(pair);
        }
        move_to(&mut arm, &start, &options).await.context("back to the start")
    }
    .await;
    let stopped = arm.command(nalgebra::Vector3::zeros(), 0).await.context("sending the stop");
    outcome?;
    stopped?;
    let (fit, pose) = solve(&pairs)?;
    Ok((pairs, fit, pose))
}

/// Drives the arm towards `target` (each axis within the speed, slowing over the last
/// half second) until it is there or the pose's time is up, then holds it still until it
/// is at rest. An unreachable pose (the governor's workspace, say) leaves the arm where it
/// stopped, with a warning.
async fn move_to(arm: &mut crate::arm::Arm, target: &nalgebra::Vector3<f64>, options: &HandEyeOptions) -> anyhow::Result<()> {
    let wait = std::time::Duration::from_secs(5);
    let deadline = tokio::time::Instant::now() + options.pose_timeout;
    arm.forget();
    let mut from: Option<nalgebra::Vector3<f64>> = None;
    loop {
        let Some(state) = arm.next(wait).await? else { continue };
        let error = target - state.position_m;
        let out_of_time = tokio::time::Instant::now() > deadline;
        let from = *from.get_or_insert(state.position_m);
        // An arm that did not move a fifth of the way in the pose's time is not following.
        anyhow::ensure!(
            !(out_of_time && (state.position_m - from).norm() < 0.2 * (target - from).norm()),
            "the arm did not move towards the pose in {} s: is the robot edge's e-stop latched, or its allowed_planner not this sender?",
            options.pose_timeout.as_secs_f64()
        );
        let hold = error.amax() <= REACHED_M || out_of_time;
        let u = if hold { nalgebra::Vector3::zeros() } else { (error / APPROACH_S).map(|v| v.clamp(-options.speed_mps, options.speed_mps)) };
        arm.command(u, state.seq).await?;
        if hold && arm.at_rest(options.rest_m) {
            if out_of_time && error.amax() > REACHED_M {
                tracing::warn!(off_mm = 1e3 * error.norm(), "the pose was not reached in time: taken where the arm stopped");
            }
            return Ok(());
        }
    }
}

/// Asks the camera edge for the marker while holding the arm still, and pairs it with
/// the arm's position. Refused when the arm moved while the camera looked.
async fn look(session: &zenoh::Session, arm: &mut crate::arm::Arm, marker_key: &zenoh::key_expr::OwnedKeyExpr, options: &HandEyeOptions) -> anyhow::Result<Pair> {
    use shapeservo_protocol::{MarkerReply, decode};
    let before = *arm.recent().back().context("no robot state yet")?;
    let replies = session
        .get(format!("{marker_key}?frames={}", options.frames))
        .timeout(std::time::Duration::from_secs(10))
        .await
        .map_err(|e| anyhow::anyhow!("asking {marker_key}: {e}"))?;
    let wait = std::time::Duration::from_secs(5);
    let reply = loop {
        tokio::select! {
            reply = replies.recv_async() => break reply,
            state = arm.next(wait) => if let Some(state) = state? {
                arm.command(nalgebra::Vector3::zeros(), state.seq).await?;
            },
        }
    };
    let reply = reply.map_err(|_| anyhow::anyhow!("no camera edge answered on {marker_key}: is it running, with a marker colour in its config?"))?;
    let reply: MarkerReply = match reply.result() {
        Ok(sample) => decode(&sample.payload().to_bytes()).with_context(|| format!("the reply on {marker_key} is not a MarkerReply"))?,
        Err(e) => anyhow::bail!("the camera edge refused: {}", e.payload().try_to_string().unwrap_or_default()),
    };
    let Some(camera_m) = reply.position_m else {
        anyhow::bail!("the marker was in none of the {} frames ({}): is it in view?", reply.frames, reply.message);
    };
    let after = *arm.recent().back().context("no robot state yet")?;
    let moved = (after - before).norm();
    anyhow::ensure!(moved <= options.rest_m, "the arm moved {:.2} mm while the camera looked", 1e3 * moved);
    if reply.found < reply.frames {
        tracing::warn!(found = reply.found, frames = reply.frames, reason = %reply.message, "the marker was missing from some frames");
    }
    Ok(Pair { base_m: [after.x, after.y, after.z], camera_m })
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn the_poses_cover_the_grid_once_moving_one_axis_at_a_time() {
        for grid in [2, 3, 4] {
            let options = HandEyeOptions { grid, half_width_m: 0.05, ..HandEyeOptions::default() };
            let offsets = options.offsets();
            assert_eq!(offsets.len(), grid * grid * grid);
            for (i, a) in offsets.iter().enumerate() {
                assert!(a.amax() <= 0.05 + 1e-12);
                assert!(offsets[i + 1..].iter().all(|b| (a - b).norm() > 1e-9), "grid {grid}: {a} twice");
            }
            let step = 0.1 / (grid - 1) as f64;
            for pair in offsets.windows(2) {
                let d = (pair[1] - pair[0]).abs();
                let moved: Vec<f64> = d.iter().copied().filter(|v| *v > 1e-12).collect();
                assert!(moved.len() == 1 && (moved[0] - step).abs() < 1e-12, "grid {grid}: {} to {}", pair[0], pair[1]);
            }
        }
        assert!(HandEyeOptions { grid: 1, ..HandEyeOptions::default() }.validate().is_err());
        assert!(HandEyeOptions { speed_mps: 0.5, ..HandEyeOptions::default() }.validate().is_err());
        assert!(HandEyeOptions { frames: 0, ..HandEyeOptions::default() }.validate().is_err());
    }
}
