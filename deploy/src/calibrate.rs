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
