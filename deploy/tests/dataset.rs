//! Training data from a cell's recording: the sim's babbling published as a cell would
//! (observations from the camera edge, states from the robot edge, each received a few
//! milliseconds after it was made), written by the MCAP recorder, and read back as the
//! transitions that were babbled.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::path::{Path, PathBuf};

use shapeservo_deploy::dataset::{is_mcap, transitions};
use shapeservo_deploy::record::{McapRecorder, RecordOptions, read_recording};
use shapeservo_protocol::{CameraId, CellId, FilledFrom, RobotId, encode, keys, samples};
use shapeservo_sim::{BabbleSample, ObjectKind, Scenario, babble};

const PERIOD_NS: u64 = 100_000_000;

fn babbled(n: usize) -> Vec<BabbleSample> {
    babble(&Scenario::default_for(ObjectKind::Cable), n, 7).unwrap()
}

fn file(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("shapeservo-dataset-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir.join(name)
}

/// The babbled shapes c_0 … c_n and the gripper positions r_0 … r_n.
fn trajectory(samples: &[BabbleSample]) -> (Vec<Vec<[f64; 3]>>, Vec<[f64; 3]>) {
    let mut shapes: Vec<Vec<[f64; 3]>> = samples.iter().map(|s| s.c_k.iter().map(|p| [p.x, p.y, p.z]).collect()).collect();
    let last = samples.last().unwrap();
    shapes.push(last.c_next.iter().map(|p| [p.x, p.y, p.z]).collect());
    let mut positions: Vec<[f64; 3]> = samples.iter().map(|s| [s.r_k.x, s.r_k.y, s.r_k.z]).collect();
    let end = last.r_k + last.u_k * (PERIOD_NS as f64 * 1e-9);
    positions.push([end.x, end.y, end.z]);
    (shapes, positions)
}

/// Writes an MCAP file at `path`: for each k, the robot state at r_k (stamped k periods on
/// the robot's clock, received 5 ms later) and then observation k of `camera` (received
/// 30 ms after the state was made); the observations in `hidden` miss a point.
fn record(path: &Path, shapes: &[Vec<[f64; 3]>], positions: &[[f64; 3]], camera: &str, hidden: &[usize]) {
    let cell = CellId::new("lab").unwrap();
    let camera_id = CameraId::new(camera).unwrap();
    let robot = RobotId::new("ur5").unwrap();
    let mut recorder = McapRecorder::new(std::fs::File::create(path).unwrap(), RecordOptions::default()).unwrap();
    for (k, (shape, position)) in shapes.iter().zip(positions).enumerate() {
        let t = k as u64 * PERIOD_NS;
        let mut state = samples::robot_state();
        state.robot = robot.clone();
        state.header.seq = k as u64;
        state.header.stamp_ns = 1_000_000_000 + t;
        state.position_m = *position;
        recorder.record(keys::robot_state(&cell, &robot).unwrap().as_str(), &encode(&state).unwrap(), t + 5_000_000).unwrap();
        let mut obs = samples::observation(shape.len(), 18);
        obs.camera = camera_id.clone();
        obs.header.seq = k as u64;
        obs.points = shape.clone();
        obs.usable = true;
        obs.filled_from = FilledFrom::None;
        obs.visible = vec![true; shape.len()];
        if hidden.contains(&k) {
            obs.visible[3] = false;
            obs.filled_from = FilledFrom::Hold;
        }
        recorder.record(keys::observation(&cell, &camera_id).unwrap().as_str(), &encode(&obs).unwrap(), t + 30_000_000).unwrap();
    }
    recorder.finish().unwrap();
}

#[test]
fn a_recording_of_babbling_gives_back_the_babbled_transitions() {
    let babbled = babbled(40);
    let (shapes, positions) = trajectory(&babbled);
    let path = file("babble.mcap");
    record(&path, &shapes, &positions, "d455", &[]);
    let bytes = std::fs::read(&path).unwrap();
    assert!(is_mcap(&bytes));
    let extracted = transitions(&read_recording(&bytes).unwrap(), None, None).unwrap();
    assert_eq!((extracted.observations, extracted.clear_observations, extracted.robot_states), (41, 41, 41));
    assert_eq!(extracted.samples.len(), 40);
    for (got, want) in extracted.samples.iter().zip(&babbled) {
        assert_eq!(got.c_k, want.c_k);
        assert_eq!(got.c_next, want.c_next);
        assert!((got.r_k - want.r_k).norm() < 1e-12);
        assert!((got.u_k - want.u_k).norm() < 1e-9, "u {} against {}", got.u_k, want.u_k);
    }
}

#[test]
fn filled_frames_are_left_out_and_two_cameras_need_a_choice() {
    let (shapes, positions) = trajectory(&babbled(20));
    let path = file("hidden.mcap");
    record(&path, &shapes, &positions, "d455", &[5, 12]);
    let extracted = transitions(&read_recording(&std::fs::read(&path).unwrap()).unwrap(), None, None).unwrap();
    // 20 pairs, less the two on each side of each filled frame.
    assert_eq!(extracted.clear_observations, 19);
    assert_eq!(extracted.samples.len(), 16);
    assert!(extracted.samples.iter().all(|s| ![4, 5, 11, 12].contains(&s.tick)));

    // A second camera in the same recording: refused until one is chosen.
    let other = file("other.mcap");
    record(&other, &shapes, &positions, "side", &[]);
    let mut both = read_recording(&std::fs::read(&path).unwrap()).unwrap();
    both.extend(read_recording(&std::fs::read(&other).unwrap()).unwrap());
    let err = transitions(&both, None, None).unwrap_err().to_string();
    assert!(err.contains("2 cameras (d455, side): choose one with --camera"), "{err}");
    assert_eq!(transitions(&both, Some("side"), None).unwrap().samples.len(), 20);
    assert!(transitions(&both, Some("top"), None).unwrap_err().to_string().contains("no observation of camera top"));

    // An unusable first observation (which carries no points) does not set the point count.
    let mut messages = read_recording(&std::fs::read(&other).unwrap()).unwrap();
    let first = messages.iter_mut().find(|m| m.key.contains("observation")).unwrap();
    let mut obs: shapeservo_protocol::Observation = shapeservo_protocol::decode(&first.payload).unwrap();
    (obs.usable, obs.points, obs.visible, obs.features) = (false, Vec::new(), Vec::new(), Vec::new());
    first.payload = encode(&obs).unwrap();
    assert_eq!(transitions(&messages, None, None).unwrap().samples.len(), 19);
    // None measured in full: said so, not an empty data set.
    for m in messages.iter_mut().filter(|m| m.key.contains("observation")) {
        let mut obs: shapeservo_protocol::Observation = shapeservo_protocol::decode(&m.payload).unwrap();
        (obs.usable, obs.points, obs.visible, obs.features) = (false, Vec::new(), Vec::new(), Vec::new());
        m.payload = encode(&obs).unwrap();
    }
    assert!(transitions(&messages, None, None).unwrap_err().to_string().contains("none of the recording's 21 observations"));
}

/// `shapeservo train --data run.mcap`: the recording's transitions are what it trains on.
#[test]
fn train_takes_a_recording_as_its_data() {
    let (shapes, positions) = trajectory(&babbled(60));
    let path = file("train.mcap");
    record(&path, &shapes, &positions, "d455", &[]);
    let trainer = PathBuf::from(env!("CARGO_BIN_EXE_shapeservo")).with_file_name("shapeservo-train");
    assert!(trainer.exists(), "{} is built with the workspace", trainer.display());
    let out = file("from-recording.spn");
    let run = std::process::Command::new(env!("CARGO_BIN_EXE_shapeservo"))
        .args(["train", "--object", "cable", "--data", path.to_str().unwrap(), "--seconds", "3", "--force", "--out", out.to_str().unwrap()])
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&run.stderr);
    assert!(run.status.success(), "{stderr}");
    assert!(stderr.contains("61 observations (61 measured in full), 61 robot states: 60 transitions"), "{stderr}");
    assert!(out.exists());
}
