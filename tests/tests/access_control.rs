//! The shipped routers' access control on loopback, with a robot edge behind them:
//! sessions log in with their role's user name (`deploy/zenoh/router-acl.json5`) or present
//! their role's certificate (`router-tls.json5`), and only the planner's commands move the
//! arm. `router_policy.rs` checks every role against every key; this file checks the arm.
//!
//! The robot edge here trusts any sender (`allowed_planner` unset), so what refuses the
//! intruder is the router, not the node's own sender check.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::future::IntoFuture;
use std::time::Duration;

use shapeservo_edge_robot::{DriverConfig, KinematicDriver, NodeConfig, SafetyConfig, WorkspaceBox};
use shapeservo_protocol::{
    CellId, Header, MessageKind, NodeId, RobotId, RobotState, VelocityCommand, decode, encode, keys, now_ns,
};
use shapeservo_tests::routers::{Authentication, ROLES, ShippedRouter};
use shapeservo_tests::within;
use tokio::sync::oneshot;

fn command(seq: u64, vx: f64) -> Vec<u8> {
    let now = now_ns();
    // The intruder even forges the planner's name: only the login counts.
    encode(&VelocityCommand {
        header: Header::at(MessageKind::VelocityCommand, seq, NodeId::new("planner").unwrap(), now),
        velocity_mps: vec![vx, 0.0, 0.0],
        valid_until_ns: now + 300_000_000,
        observation_seq: seq,
    })
    .unwrap()
}

/// Puts commands `first..first + count` at 50 Hz (a planner's pace, so that the arm
/// follows them for a while).
async fn send_commands(session: &zenoh::Session, cell: &CellId, first: u64, vx: f64, count: u64) {
    let mut pace = tokio::time::interval(Duration::from_millis(20));
    for seq in first..first + count {
        pace.tick().await;
        let put = session.put(keys::command(cell).unwrap(), command(seq, vx));
        within("put command", put.congestion_control(zenoh::qos::CongestionControl::Block)).await.unwrap();
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_wrong_password_gets_no_session() {
    let acl = ShippedRouter::start(Authentication::Logins, "aclpassword").await;
    // Bounded by Zenoh's own connect timeout: the shared flags would retry forever, as a
    // node waiting for its router should.
    let mut args = acl.login_args("planner");
    args.zenoh_password = Some("guess".into());
    let mut wrong = args.zenoh_config().unwrap();
    wrong.insert_json5("connect/timeout_ms", "2000").unwrap();
    wrong.insert_json5("connect/retry", r#"{"period_init_ms": 500, "period_max_ms": 500, "period_increase_factor": 1.0}"#).unwrap();
    let refused = tokio::time::timeout(Duration::from_secs(8), zenoh::open(wrong).into_future()).await;
    assert!(matches!(refused, Ok(Err(_))), "a wrong password must be refused: {:?}", refused.map(|r| r.map(|s| s.zid())));
    acl.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn through_the_login_router_only_the_planner_moves_the_arm() {
    only_the_planner_moves_the_arm(Authentication::Logins, "acl").await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn through_the_tls_router_only_the_planners_certificate_moves_the_arm() {
    only_the_planner_moves_the_arm(Authentication::Certificates, "acltls").await;
}

/// Every other role, then the planner, sends the arm 25 commands towards −x and +x; the
/// robot edge behind the router must apply the planner's only.
async fn only_the_planner_moves_the_arm(authentication: Authentication, name: &str) {
    let acl = ShippedRouter::start(authentication, name).await;
    let cell = acl.cell.clone();
    let robot_session = acl.session("robot").await;
    let planner = acl.session("planner").await;
    let viewer = acl.session("viewer").await;

    let rate_hz = 50.0;
    let config = NodeConfig {
        robot: RobotId::new("arm").unwrap(),
        node_id: NodeId::new("edge-robot").unwrap(),
        rate_hz,
        allowed_planner: None,
        allowed_operator: None,
        safety: SafetyConfig {
            max_speed_mps: [0.01; 3],
            max_accel_mps2: 0.01 * rate_hz,
            workspace: WorkspaceBox { min_m: [-0.5; 3], max_m: [0.5; 3] },
            watchdog_period_s: 0.2,
            tick_period_s: 1.0 / rate_hz,
            latency_budget_s: 0.0,
            allowed_sender: None,
        },
        driver: DriverConfig::Kinematic { initial_position_m: [0.0; 3] },
    };
    let states = within("subscribe to the robot state", viewer.declare_subscriber(keys::robot_state(&cell, &config.robot).unwrap()))
        .await
        .unwrap();
    let (stop, stopped) = oneshot::channel::<()>();
    let node = {
        let (session, cell, config) = (robot_session.clone(), cell.clone(), config.clone());
        tokio::spawn(async move {
            shapeservo_edge_robot::run_node(&session, &cell, &config, KinematicDriver::new(nalgebra::Vector3::zeros())?, async {
                let _ = stopped.await;
            })
            .await
        })
    };
    // The robot edge is up once the viewer has its first state.
    let next_state = async || decode::<RobotState>(&within("a robot state", states.recv_async()).await.unwrap().payload().to_bytes()).unwrap();
    let mut seen = vec![next_state().await];

    // 25 commands from each other role (seq 1–25, 101–125, …, towards −x), then 10 from
    // the planner's (seq 1001–1010, towards +x). Every robot state up to the first that
    // applies one of the planner's is kept: none may have applied an intruder's.
    let mut intruders = Vec::new();
    for (i, role) in ROLES.iter().filter(|r| **r != "planner").enumerate() {
        let intruder = acl.session(role).await;
        send_commands(&intruder, &cell, 1 + 100 * i as u64, -0.01, 25).await;
        intruders.push(intruder);
    }
    send_commands(&planner, &cell, 1001, 0.01, 10).await;
    while !seen.last().and_then(|s| s.last_command_seq).is_some_and(|seq| seq > 1000) {
        seen.push(next_state().await);
    }
    let intruders_applied = seen.iter().filter(|s| s.last_command_seq.is_some_and(|seq| seq <= 1000)).count();
    let most_negative = seen.iter().map(|s| s.position_m[0]).fold(0.0, f64::min);
    println!(
        "{authentication:?}: {} robot states: {intruders_applied} followed an intruder's command, lowest x {most_negative:.2e} m; the planner's command {:?} applied",
        seen.len(),
        seen.last().and_then(|s| s.last_command_seq)
    );
    assert_eq!(intruders_applied, 0, "{authentication:?}: a command from another role reached the arm");
    assert!(most_negative >= 0.0, "the arm moved towards the intruder's −x: {most_negative}");
    // The same commands from the planner's login are obeyed.
    while seen.last().is_some_and(|s| s.position_m[0] <= 0.0) {
        seen.push(next_state().await);
    }

    let _ = stop.send(());
    within("robot edge stops", node).await.unwrap().unwrap();
    for s in intruders.into_iter().chain([viewer, planner, robot_session]) {
        let _ = within("close", s.close()).await;
    }
    acl.stop().await;
}

/// The sim's keys carry a verbatim chunk (`@sim`), which `**` in an access rule does not
/// match: the router config names them apart, so that a camera edge behind it receives
/// the robot edge's world, and only the robot's login may publish it.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_sim_world_passes_the_router_from_the_robot_login_only() {
    let acl = ShippedRouter::start(Authentication::Logins, "aclsim").await;
    let robot = acl.session("robot").await;
    let camera = acl.session("camera").await;
    let viewer = acl.session("viewer").await;
    let key = keys::world(&acl.cell).unwrap();
    // The viewer listens as the camera edge would (a session's own puts reach its own
    // subscribers without the router, so the forger cannot be the listener).
    let worlds = within("subscribe to the world", viewer.declare_subscriber(&key)).await.unwrap();
    // The robot puts until the viewer's subscription has reached the router and a world
    // arrives.
    let mut pace = tokio::time::interval(Duration::from_millis(20));
    loop {
        pace.tick().await;
        within("the robot's world", robot.put(&key, b"from the robot".to_vec())).await.unwrap();
        if worlds.try_recv().unwrap().is_some() {
            break;
        }
    }
    // Then the camera's forged world, followed on the same session by a put on its own
    // observation key, which the router lets through: one link each way, in order, so
    // once the marker has arrived a forged world that got through would have arrived too.
    let marker_key = keys::observation(&acl.cell, &shapeservo_protocol::CameraId::new("cam").unwrap()).unwrap();
    let markers = within("subscribe to the marker", viewer.declare_subscriber(&marker_key)).await.unwrap();
    loop {
        pace.tick().await;
        within("the camera's forged world", camera.put(&key, b"from the camera".to_vec())).await.unwrap();
        within("the camera's marker", camera.put(&marker_key, b"marker".to_vec())).await.unwrap();
        if markers.try_recv().unwrap().is_some() {
            break;
        }
    }
    within("a last forged world and its marker", async {
        camera.put(&key, b"from the camera".to_vec()).await.unwrap();
        camera.put(&marker_key, b"last".to_vec()).await.unwrap();
        while markers.recv_async().await.unwrap().payload().to_bytes().as_ref() != b"last" {}
    })
    .await;
    let forged = std::iter::from_fn(|| worlds.try_recv().unwrap()).filter(|w| w.payload().to_bytes().as_ref() == b"from the camera").count();
    assert_eq!(forged, 0, "a world put by the camera's login got through");

    for s in [viewer, camera, robot] {
        let _ = within("close", s.close()).await;
    }
    acl.stop().await;
}
