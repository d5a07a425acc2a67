//! `shapeservo babble` on the sim over Zenoh: the robot edge with its sim driver, the
//! camera edge rendering its world, and the babbler in the planner's place. The arm must
//! explore within the limits through the governor, and the recording must give the
//! transitions `shapeservo train --data` learns from.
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
