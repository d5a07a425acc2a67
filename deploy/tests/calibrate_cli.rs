//! `shapeservo calibrate` writes the pose file `record --camera-pose` reads, and refuses
//! poses that cannot determine it.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion};
use shapeservo_deploy::calibrate::Pair;

#[test]
fn the_pose_file_round_trips_into_a_recordings_camera_pose_and_flat_poses_are_refused() {
    let dir = std::env::temp_dir().join(format!("shapeservo-calibrate-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let base_from_camera = Isometry3::from_parts(Translation3::new(0.5, -0.8, 0.6), UnitQuaternion::from_euler_angles(-1.9, 0.0, 0.4));
    let camera_from_base = base_from_camera.inverse();
    let corners = [(-1.0, -1.0, -1.0), (1.0, -1.0, -1.0), (-1.0, 1.0, -1.0), (1.0, 1.0, -1.0), (-1.0, -1.0, 1.0), (1.0, 1.0, 1.0)];
    let pairs: Vec<Pair> = corners
        .iter()
        .map(|(x, y, z)| {
            let b = Point3::new(0.45 + 0.05 * x, 0.05 * y, 0.2 + 0.05 * z);
            let c = camera_from_base * b;
            Pair { base_m: [b.x, b.y, b.z], camera_m: [c.x, c.y, c.z] }
        })
        .collect();
    let (pairs_file, pose_file) = (dir.join("pairs.json"), dir.join("pose.json"));
    std::fs::write(&pairs_file, serde_json::to_string(&pairs).unwrap()).unwrap();
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_shapeservo"))
        .args(["calibrate", "hand-eye", "--pairs", pairs_file.to_str().unwrap(), "--out", pose_file.to_str().unwrap()])
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    assert!(String::from_utf8_lossy(&out.stdout).contains("rms residual 0.00 mm over 6 poses"));
    let pose = shapeservo_deploy::record::camera_pose(Some(&pose_file), None).unwrap().unwrap();
    for (a, b) in pose.translation_m.iter().zip(base_from_camera.translation.vector.iter()) {
        assert!((a - b).abs() < 1e-9);
    }
    // Four poses in one plane leave the rotation open.
    std::fs::write(&pairs_file, serde_json::to_string(&pairs[..4]).unwrap()).unwrap();
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_shapeservo"))
        .args(["calibrate", "hand-eye", "--pairs", pairs_file.to_str().unwrap(), "--out", pose_file.to_str().unwrap()])
        .output()
        .unwrap();
    assert!(!out.status.success() && String::from_utf8_lossy(&out.stderr).contains("do not span 3D"));
    std::fs::remove_dir_all(&dir).ok();
}
