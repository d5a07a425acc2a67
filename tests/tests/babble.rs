//! The tools that move the arm in the planner's place, on the sim over Zenoh: the robot
//! edge with its sim driver, the camera edge rendering its world, and the tool.
//! - `shapeservo babble`: the arm must explore within the limits through the governor,
//!   and the recording must give the transitions `shapeservo train --data` learns from.
//! - `shapeservo calibrate hand-eye`: the arm is moved to the poses, the camera edge finds
//!   the marker at each, and the camera's pose comes out as the sim's.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::path::Path;
use std::time::Duration;

use shapeservo_deploy::babble::{BabbleOptions, babble};
use shapeservo_deploy::dataset::transitions;
use shapeservo_deploy::record::read_recording;
use shapeservo_edge_camera::node::NodeConfig as CameraConfig;
use shapeservo_edge_robot::NodeConfig as RobotConfig;
use shapeservo_protocol::CellId;
use shapeservo_sim::{ObjectKind, Scenario};
use shapeservo_tests::{free_port, open_listening_peer, open_peer, start_remote_sim_camera, start_robot_edge, within};

const RATE_HZ: f64 = 20.0;

#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn babbling_explores_through_the_governor_and_its_recording_is_training_data() {
    let cell = CellId::new(format!("babble{}", free_port())).unwrap();
    let scenario = Scenario::default_for(ObjectKind::Cable);
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../edge-robot/config/edge-robot.node.sim.json");
    let mut robot_config = RobotConfig::from_file(&path).unwrap();
    robot_config.rate_hz = RATE_HZ;
    robot_config.safety.tick_period_s = 1.0 / RATE_HZ;
    robot_config.safety.max_accel_mps2 = robot_config.safety.max_speed_mps[0] * RATE_HZ;

    let (robot_session, robot_port) = open_listening_peer(cell.as_str(), &[]).await;
    let (camera_session, camera_port) = open_listening_peer(cell.as_str(), &[robot_port]).await;
    let test = open_peer(cell.as_str(), None, &[robot_port, camera_port]).await;
    let robot = start_robot_edge(&robot_session, &cell, &robot_config);
    let camera = start_remote_sim_camera(&camera_session, &cell, CameraConfig::for_sim(&scenario), &scenario);

    let dir = std::env::temp_dir().join(format!("shapeservo-babble-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let out = dir.join("run.mcap");
    let options = BabbleOptions { speed_mps: 0.01, half_width_m: 0.01, persistence: 0.8, duration: Duration::from_secs(5), seed: 4 };
    let sender = robot_config.allowed_planner.clone().unwrap();
    let summary = within("babbling", babble(&test, &cell, &robot_config.robot, &sender, options, &out, std::future::pending()))
        .await
        .unwrap();
    assert!(summary.robot_states >= 60, "{summary:?}");
    assert!(summary.reach_m.iter().all(|r| *r > 0.002 && *r <= 0.0125), "every axis explored, inside the box: {summary:?}");

    let extracted = transitions(&read_recording(&std::fs::read(&out).unwrap()).unwrap(), None, None).unwrap();
    println!("{summary:?}\n{} transitions of {} observations", extracted.samples.len(), extracted.observations);
    assert!(extracted.samples.len() >= 40, "{} transitions of {} observations", extracted.samples.len(), extracted.observations);
    for s in &extracted.samples {
        // The governor's limit (0.01 m/s per axis), with the slack of matching states to frames.
        assert!(s.u_k.amax() <= 0.0125, "u_k {} past the limit", s.u_k);
        assert_eq!(s.c_k.len(), scenario.sample_points);
    }
    let moving = extracted.samples.iter().filter(|s| s.u_k.norm() > 0.003).count();
    assert!(moving * 2 > extracted.samples.len(), "the arm stood still in {} of {}", extracted.samples.len() - moving, extracted.samples.len());

    // With a planner live in the cell, babbling is refused before it sends anything. The
    // babbler's session must have seen the token first: its liveliness subscriber says so.
    let planner_key = shapeservo_protocol::keys::alive(&cell, shapeservo_protocol::keys::Role::Planner, &sender).unwrap();
    let seen = within("watch the planners", test.liveliness().declare_subscriber(&planner_key)).await.unwrap();
    let planner_token = within("declare a planner's token", camera_session.liveliness().declare_token(&planner_key)).await.unwrap();
    within("the token reaches the babbler", seen.recv_async()).await.unwrap();
    let refused = within("babbling refused", babble(&test, &cell, &robot_config.robot, &sender, options, &dir.join("no.mcap"), std::future::pending()))
        .await
        .unwrap_err()
        .to_string();
    assert!(refused.contains("a planner is live") && refused.contains("planner"), "{refused}");
    assert!(!dir.join("no.mcap").exists(), "a refused run wrote a file");
    drop(planner_token);

    robot.stop().await.unwrap();
    camera.stop().await.unwrap();
    std::fs::remove_dir_all(&dir).ok();
}

#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn hand_eye_calibration_moves_the_arm_and_finds_the_sim_cameras_pose_to_2_mm_and_half_a_degree() {
    let cell = CellId::new(format!("handeye{}", free_port())).unwrap();
    // The sheet's scene, with its camera moved 10 cm aside and 5 cm up: nothing about the
    // pose is known to the calibration.
    let mut scenario = Scenario::default_for(ObjectKind::Sheet);
    scenario.camera.position_m[0] += 0.1;
    scenario.camera.position_m[2] += 0.05;
    scenario.occluder.schedule = shapeservo_sim::OccluderSchedule::Off;
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../edge-robot/config/edge-robot.node.sim.json");
    let mut robot_config = RobotConfig::from_file(&path).unwrap();
    robot_config.rate_hz = RATE_HZ;
    let dir = std::env::temp_dir().join(format!("shapeservo-handeye-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let scenario_file = dir.join("scenario.json");
    std::fs::write(&scenario_file, serde_json::to_string(&scenario).unwrap()).unwrap();
    robot_config.driver = shapeservo_edge_robot::DriverConfig::Sim { scenario_file: Some(scenario_file), object: None };
    robot_config.safety.tick_period_s = 1.0 / RATE_HZ;
    // A sim arm may move faster than the paper's 0.01 m/s, so the test takes seconds.
    robot_config.safety.max_speed_mps = [0.1; 3];
    robot_config.safety.max_accel_mps2 = 0.1 * RATE_HZ;
    robot_config.safety.workspace = shapeservo_edge_robot::WorkspaceBox { min_m: [0.3, -0.4, 0.1], max_m: [1.0, 0.4, 0.8] };

    let (robot_session, robot_port) = open_listening_peer(cell.as_str(), &[]).await;
    let (camera_session, camera_port) = open_listening_peer(cell.as_str(), &[robot_port]).await;
    let test = open_peer(cell.as_str(), None, &[robot_port, camera_port]).await;
    let robot = start_robot_edge(&robot_session, &cell, &robot_config);
    let camera_config = CameraConfig::for_sim(&scenario);
    let camera_id = camera_config.camera.clone();
    // Each camera edge is waited for by its liveliness token, as the tool looks for it.
    let camera_up = |node: &shapeservo_protocol::NodeId| {
        let key = shapeservo_protocol::keys::alive(&cell, shapeservo_protocol::keys::Role::Camera, node).unwrap();
        let test = test.clone();
        async move {
            let seen = test.liveliness().declare_subscriber(&key).history(true).await.unwrap();
            while seen.recv_async().await.unwrap().kind() != zenoh::sample::SampleKind::Put {}
        }
    };
    let watching = camera_up(&camera_config.node_id);
    let camera = start_remote_sim_camera(&camera_session, &cell, camera_config, &scenario);
    within("the camera edge is up", watching).await;

    // `shapeservo calibrate hand-eye` itself, as the guide runs it, a peer of the two nodes.
    let bin = shapeservo_tests::workspace_binaries(&["shapeservo"]);
    let calibrate = |extra: &[&str]| {
        let mut command = std::process::Command::new(bin.join("shapeservo"));
        command.args(["calibrate", "hand-eye", "--grid", "2", "--half-width-m", "0.05", "--speed-mps", "0.1", "--frames", "3"]);
        command.args(["--cell", cell.as_str(), "--camera", camera_id.as_str(), "--mode", "peer", "--no-multicast-scouting"]);
        command.args(["-e", &shapeservo_tests::endpoint(robot_port), "-e", &shapeservo_tests::endpoint(camera_port)]);
        command.args(extra).env("RUST_LOG", "warn");
        async move { tokio::task::spawn_blocking(move || command.output()).await.unwrap() }
    };
    let (pose_file, pairs_file) = (dir.join("pose.json"), dir.join("pairs.json"));
    // Nine moves of up to 10 cm at 10 cm/s, each then held until at rest and seen.
    let run = tokio::time::timeout(Duration::from_secs(120), calibrate(&["-o", pose_file.to_str().unwrap(), "--save-pairs", pairs_file.to_str().unwrap()]))
        .await
        .expect("the calibration took over 120 s")
        .unwrap();
    let stdout = String::from_utf8_lossy(&run.stdout);
    assert!(run.status.success(), "{stdout}\n{}", String::from_utf8_lossy(&run.stderr));
    println!("{stdout}");
    let pairs: Vec<shapeservo_deploy::calibrate::Pair> = serde_json::from_str(&std::fs::read_to_string(&pairs_file).unwrap()).unwrap();
    let pose: shapeservo_deploy::record::foxglove::CameraInBase = serde_json::from_str(&std::fs::read_to_string(&pose_file).unwrap()).unwrap();
    let found = pose.camera_from_base().inverse();
    let truth = shapeservo_sim::World::new(&scenario).unwrap().camera_from_world().inverse();
    let position_error = (found.translation.vector - truth.translation.vector).norm();
    let angle_error = found.rotation.angle_to(&truth.rotation).to_degrees();
    println!("{} poses: camera off by {:.2} mm and {:.3}°", pairs.len(), 1e3 * position_error, angle_error);
    assert_eq!(pairs.len(), 8);
    let xs: Vec<f64> = pairs.iter().map(|p| p.base_m[0]).collect();
    let spread = xs.iter().copied().fold(f64::NEG_INFINITY, f64::max) - xs.iter().copied().fold(f64::INFINITY, f64::min);
    assert!((spread - 0.1).abs() < 0.003, "the poses span {spread} m in x, not the box's 0.1 m");
    assert!(position_error < 0.002 && angle_error < 0.5, "{position_error} m, {angle_error}°");

    // Commands from a sender the robot edge does not follow move nothing: stopped, with
    // why, once the first pose's time is up.
    let run = tokio::time::timeout(Duration::from_secs(60), calibrate(&["-o", dir.join("none.json").to_str().unwrap(), "--sender", "not-the-planner", "--pose-timeout-s", "2"]))
        .await
        .expect("the refusal took over 60 s")
        .unwrap();
    let stderr = String::from_utf8_lossy(&run.stderr);
    assert!(!run.status.success() && stderr.contains("did not move towards the pose"), "{stderr}");

    // A camera edge that knows no marker colour answers no marker query: a clear error,
    // and no pose file.
    camera.stop().await.unwrap();
    let mut blind = CameraConfig::for_sim(&scenario);
    blind.extraction.marker = None;
    blind.node_id = shapeservo_protocol::NodeId::new("camera-without-marker").unwrap();
    let watching = camera_up(&blind.node_id);
    let camera = start_remote_sim_camera(&camera_session, &cell, blind, &scenario);
    within("the second camera edge is up", watching).await;
    let no_pose = dir.join("none.json");
    // It fails at the first pose, after one move.
    let run = tokio::time::timeout(Duration::from_secs(60), calibrate(&["-o", no_pose.to_str().unwrap()]))
        .await
        .expect("the refusal took over 60 s")
        .unwrap();
    let stderr = String::from_utf8_lossy(&run.stderr);
    assert!(!run.status.success() && stderr.contains("no camera edge answered"), "{stderr}");
    assert!(!no_pose.exists());

    robot.stop().await.unwrap();
    camera.stop().await.unwrap();
    std::fs::remove_dir_all(&dir).ok();
}
