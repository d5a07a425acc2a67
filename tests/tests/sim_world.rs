//! The robot edge's sim world and the camera edge agree over Zenoh.
//!
//! Three peers on loopback: the robot edge node with its sim driver, the camera edge node
//! rendering the robot's `WorldState`s (`--source remote-sim`), and the test, which
//! commands the gripper as a planner would and keeps every world state it sees as ground
//! truth. Each observation is matched to the world state of the same tick: the extracted
//! cable must lie on the simulated one, start at the gripper, and follow it as it moves.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::collections::HashMap;
use std::path::Path;
use std::sync::{Arc, Mutex};
use std::time::Duration;

use nalgebra::{Point3, Vector3};
use shapeservo_edge_camera::node::NodeConfig as CameraConfig;
use shapeservo_edge_robot::NodeConfig as RobotConfig;
use shapeservo_protocol::{
    CellId, Header, MessageKind, NodeId, Observation, RobotState, VelocityCommand, WorldState, decode, encode, keys,
    now_ns,
};
use shapeservo_sim::{Camera, ObjectKind, Scenario};
use shapeservo_tests::{STEP_TIMEOUT, free_port, open_listening_peer, open_peer, start_remote_sim_camera, start_robot_edge, within};

const RATE_HZ: f64 = 20.0;

fn robot_config() -> RobotConfig {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../edge-robot/config/edge-robot.node.sim.json");
    let mut config = RobotConfig::from_file(&path).unwrap();
    config.rate_hz = RATE_HZ;
    config.safety.tick_period_s = 1.0 / RATE_HZ;
    config.safety.max_accel_mps2 = config.safety.max_speed_mps[0] * RATE_HZ;
    config
}

/// Distance from `p` to the polyline through `nodes`.
fn distance_to_polyline(p: &Point3<f64>, nodes: &[Point3<f64>]) -> f64 {
    nodes
        .windows(2)
        .map(|w| {
            let (a, b) = (w[0], w[1]);
            let ab = b - a;
            let t = ((p - a).dot(&ab) / ab.norm_squared().max(1e-18)).clamp(0.0, 1.0);
            (p - (a + ab * t)).norm()
        })
        .fold(f64::INFINITY, f64::min)
}

struct Agreement {
    mean_mm: f64,
    max_mm: f64,
    /// Distance from the first observed point to the gripper end of the cable.
    start_to_gripper_mm: f64,
}

/// How well `obs` (camera frame) lies on the world state's cable (world frame).
fn agreement(obs: &Observation, world: &WorldState, camera: &Camera) -> Agreement {
    let camera_from_world = camera.extrinsics().camera_from_world;
    let truth: Vec<Point3<f64>> =
        world.nodes.iter().map(|n| camera_from_world * Point3::from(Vector3::from(*n))).collect();
    let d: Vec<f64> = obs.points.iter().map(|p| distance_to_polyline(&Point3::from(Vector3::from(*p)), &truth)).collect();
    let gripper_end = truth.iter().min_by(|a, b| {
        let g = camera_from_world * Point3::from(Vector3::from(world.gripper_m));
        (**a - g).norm().total_cmp(&(**b - g).norm())
    });
    let start = Point3::from(Vector3::from(obs.points[0]));
    Agreement {
        mean_mm: 1e3 * d.iter().sum::<f64>() / d.len() as f64,
        max_mm: 1e3 * d.iter().copied().fold(0.0, f64::max),
        start_to_gripper_mm: 1e3 * (start - gripper_end.unwrap()).norm(),
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn the_sim_driver_and_the_sim_camera_agree_on_the_world() {
    let cell = CellId::new(format!("world{}", free_port())).unwrap();
    let scenario = Scenario::default_for(ObjectKind::Cable);
    let camera = Camera::new(&scenario).unwrap();

    // A full mesh: the robot listens, the camera listens and dials the robot, the test
    // dials both.
    let (robot_session, robot_port) = open_listening_peer(cell.as_str(), &[]).await;
    let (camera_session, camera_port) = open_listening_peer(cell.as_str(), &[robot_port]).await;
    let test = open_peer(cell.as_str(), None, &[robot_port, camera_port]).await;

    let worlds: Arc<Mutex<HashMap<u64, WorldState>>> = Arc::default();
    let _world_sub = {
        let worlds = worlds.clone();
        within(
            "declare world subscriber",
            test.declare_subscriber(keys::world(&cell).unwrap()).callback(move |s| {
                let w: WorldState = decode(&s.payload().to_bytes()).unwrap();
                worlds.lock().unwrap().insert(w.header.seq, w);
            }),
        )
        .await
        .unwrap()
    };
    let config = CameraConfig::for_sim(&scenario);
    let observations =
        within("declare observation subscriber", test.declare_subscriber(keys::observation(&cell, &config.camera).unwrap()))
            .await
            .unwrap();
    let states = within("declare state subscriber", test.declare_subscriber(keys::robot_state(&cell, &robot_config().robot).unwrap()))
        .await
        .unwrap();

    let robot = start_robot_edge(&robot_session, &cell, &robot_config());
    let camera_node = start_remote_sim_camera(&camera_session, &cell, config, &scenario);

    // The first observation of the world at rest.
    let first = loop {
        let s = within("first observation", observations.recv_async()).await.unwrap();
        let obs: Observation = decode(&s.payload().to_bytes()).unwrap();
        if obs.usable && worlds.lock().unwrap().contains_key(&obs.header.seq) {
            break obs;
        }
    };
    let r0 = decode::<RobotState>(&within("robot state", states.recv_async()).await.unwrap().payload().to_bytes())
        .unwrap()
        .position_m;

    // Command the gripper along +y at the speed limit for 1.5 s, as the planner would.
    let commander = {
        let (test, cell) = (test.clone(), cell.clone());
        let sender: NodeId = robot_config().allowed_planner.unwrap();
        tokio::spawn(async move {
            for seq in 0..(1.5 * RATE_HZ) as u64 {
                let now = now_ns();
                let cmd = VelocityCommand {
                    header: Header::at(MessageKind::VelocityCommand, seq, sender.clone(), now),
                    velocity_mps: vec![0.0, 0.01, 0.0],
                    valid_until_ns: now + 200_000_000,
                    observation_seq: seq,
                };
                test.put(keys::command(&cell).unwrap(), encode(&cmd).unwrap()).await.unwrap();
                // The planner's rate (pacing, not synchronisation).
                tokio::time::sleep(Duration::from_secs_f64(1.0 / RATE_HZ)).await;
            }
        })
    };
    within("commands sent", commander).await.unwrap();
    // The arm has stopped once a robot state reports the last command applied and
    // then, the commands expired, a zero velocity: the sim's cable rests at every tick.
    let last_seq = (1.5 * RATE_HZ) as u64 - 1;
    within("the arm applies the last command, then stops", async {
        let mut applied_last = false;
        loop {
            let state: RobotState = decode(&states.recv_async().await.unwrap().payload().to_bytes()).unwrap();
            applied_last |= state.last_command_seq == Some(last_seq);
            if applied_last && state.applied_velocity_mps == [0.0; 3] {
                break;
            }
        }
    })
    .await;

    // Every observation from here on, matched to its tick's world state (those of the
    // motion, still queued, are dropped).
    let _ = observations.drain().count();
    let mut matched = Vec::new();
    let deadline = tokio::time::Instant::now() + STEP_TIMEOUT;
    while matched.len() < 10 {
        assert!(tokio::time::Instant::now() < deadline, "only {} observations matched a world state", matched.len());
        let s = within("observation", observations.recv_async()).await.unwrap();
        let obs: Observation = decode(&s.payload().to_bytes()).unwrap();
        let world = worlds.lock().unwrap().get(&obs.header.seq).cloned();
        if let (true, Some(world)) = (obs.usable && obs.visible.iter().all(|v| *v), world) {
            matched.push((obs, world));
        }
    }
    let r1 = decode::<RobotState>(&states.drain().last().unwrap().payload().to_bytes()).unwrap().position_m;

    let first_world = worlds.lock().unwrap()[&first.header.seq].clone();
    for (obs, world) in std::iter::once((&first, &first_world)).chain(matched.iter().map(|(o, w)| (o, w))) {
        let a = agreement(obs, world, &camera);
        println!(
            "tick {}: mean {:.2} mm, max {:.2} mm, start to gripper {:.2} mm",
            obs.header.seq, a.mean_mm, a.max_mm, a.start_to_gripper_mm
        );
        assert_eq!(obs.points.len(), scenario.sample_points);
        assert!(a.mean_mm < 3.0 && a.max_mm < 15.0, "tick {}: the observed cable is off the sim's", obs.header.seq);
        assert!(a.start_to_gripper_mm < 20.0, "tick {}: the observation does not start at the gripper", obs.header.seq);
    }

    // The arm moved (the robot's own state says so, and the world agrees), and the
    // observed gripper end moved with it, by the same amount.
    let moved = Vector3::from(r1) - Vector3::from(r0);
    let (last, last_world) = matched.last().unwrap();
    let world_moved = Vector3::from(last_world.gripper_m) - Vector3::from(first_world.gripper_m);
    let seen_moved = Vector3::from(last.points[0]) - Vector3::from(first.points[0]);
    println!("robot moved {:.1} mm, world gripper {:.1} mm, observed start {:.1} mm", 1e3 * moved.norm(), 1e3 * world_moved.norm(), 1e3 * seen_moved.norm());
    assert!(moved.y > 0.01, "the arm did not follow the commands: {moved:?}");
    assert!((world_moved - moved).norm() < 1e-3, "robot state and world disagree: {moved:?} vs {world_moved:?}");
    assert!((seen_moved.norm() - moved.norm()).abs() < 5e-3, "the camera saw {seen_moved:?}, the arm moved {moved:?}");

    camera_node.stop().await.unwrap();
    robot.stop().await.unwrap();
    for s in [test, camera_session, robot_session] {
        let _ = within("close session", s.close()).await;
    }
}
