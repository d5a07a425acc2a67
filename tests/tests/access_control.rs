//! The router's access control (`deploy/zenoh/router-acl.json5`) on loopback: sessions log
//! in with their role's user name, and only the planner's commands reach the robot edge.
//!
//! The robot edge here trusts any sender (`allowed_planner` unset), so what refuses the
//! intruder is the router, not the node's own sender check.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::future::IntoFuture;
use std::path::Path;
use std::time::Duration;

use shapeservo_edge_robot::{DriverConfig, KinematicDriver, NodeConfig, SafetyConfig, WorkspaceBox};
use shapeservo_protocol::session::{Mode, ZenohArgs};
use shapeservo_protocol::{
    CellId, Header, MessageKind, NodeId, RobotId, RobotState, VelocityCommand, decode, encode, keys, now_ns,
};
use shapeservo_tests::{STEP_TIMEOUT, endpoint, free_port, within};
use tokio::sync::oneshot;

const USERS: &[(&str, &str)] =
    &[("planner", "pw-planner"), ("robot", "pw-robot"), ("camera", "pw-camera"), ("viewer", "pw-viewer")];

fn router_config(port: u16, dictionary: &Path) -> zenoh::Config {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy/zenoh/router-acl.json5");
    let mut config = zenoh::Config::from_file(&path).unwrap();
    config.insert_json5("listen/endpoints", &format!("[\"{}\"]", endpoint(port))).unwrap();
    config
        .insert_json5("transport/auth/usrpwd/dictionary_file", &serde_json::to_string(dictionary).unwrap())
        .unwrap();
    config
}

fn client(cell: &CellId, port: u16, user: &str, password: &str) -> ZenohArgs {
    let mut args = ZenohArgs::loopback(cell.clone(), Mode::Client, vec![], vec![endpoint(port)]);
    args.zenoh_user = Some(user.into());
    args.zenoh_password = Some(password.into());
    args
}

/// A router running `router-acl.json5` on loopback with the logins of `USERS`.
struct AclRouter {
    dir: std::path::PathBuf,
    cell: CellId,
    port: u16,
    router: zenoh::Session,
}

impl AclRouter {
    async fn start(cell: &str) -> Self {
        let dir = std::env::temp_dir().join(format!("shapeservo-{cell}-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let dictionary = dir.join("users.txt");
        let lines: String = USERS.iter().map(|(u, p)| format!("{u}:{p}\n")).collect();
        std::fs::write(&dictionary, lines).unwrap();
        let port = free_port();
        let router = within("open the router", zenoh::open(router_config(port, &dictionary))).await.unwrap();
        Self { dir, cell: CellId::new(cell).unwrap(), port, router }
    }

    /// A client session logged in as `user` with its password from `USERS`.
    async fn login(&self, user: &str) -> zenoh::Session {
        let (_, password) = USERS.iter().find(|(u, _)| *u == user).unwrap();
        within("open a client", client(&self.cell, self.port, user, password).open()).await.unwrap()
    }

    async fn stop(self) {
        let _ = within("close the router", self.router.close()).await;
        let _ = std::fs::remove_dir_all(&self.dir);
    }
}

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

async fn send_commands(session: &zenoh::Session, cell: &CellId, vx: f64, count: u64) {
    for seq in 1..=count {
        let put = session.put(keys::command(cell).unwrap(), command(seq, vx));
        within("put command", put.congestion_control(zenoh::qos::CongestionControl::Block)).await.unwrap();
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn only_the_planner_login_can_command_the_arm() {
    let acl = AclRouter::start("acl").await;
    let (cell, port) = (acl.cell.clone(), acl.port);
    let robot_session = acl.login("robot").await;
    let planner = acl.login("planner").await;
    let viewer = acl.login("viewer").await;
    let intruder = acl.login("camera").await;

    // A wrong password gets no session at all. (Bounded by Zenoh's own connect timeout:
    // the shared flags would retry forever, as a node waiting for its router should.)
    let mut wrong = client(&cell, port, "planner", "guess").zenoh_config().unwrap();
    wrong.insert_json5("connect/timeout_ms", "2000").unwrap();
    wrong.insert_json5("connect/retry", r#"{"period_init_ms": 500, "period_max_ms": 500, "period_increase_factor": 1.0}"#).unwrap();
    let refused = tokio::time::timeout(Duration::from_secs(8), zenoh::open(wrong).into_future()).await;
    assert!(matches!(refused, Ok(Err(_))), "a wrong password must be refused: {:?}", refused.map(|r| r.map(|s| s.zid())));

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
    let alive = keys::alive(&cell, keys::Role::Robot, &config.node_id).unwrap();
    let deadline = tokio::time::Instant::now() + STEP_TIMEOUT;
    while within("liveliness", planner.liveliness().get(&alive)).await.unwrap().recv_async().await.is_err() {
        assert!(tokio::time::Instant::now() < deadline, "the robot edge never came up");
        tokio::time::sleep(Duration::from_millis(50)).await;
    }
    let latest = |states: &zenoh::pubsub::Subscriber<zenoh::handlers::FifoChannelHandler<zenoh::sample::Sample>>| {
        states.drain().last().map(|s| decode::<RobotState>(&s.payload().to_bytes()).unwrap())
    };

    // 25 commands from the camera's login: the router drops every one.
    send_commands(&intruder, &cell, 0.01, 25).await;
    tokio::time::sleep(Duration::from_millis(200)).await;
    let after_intruder = latest(&states).expect("the viewer sees the robot state");
    println!(
        "intruder: 25 commands sent, {} applied (last applied seq {:?}), position {:?}",
        u64::from(after_intruder.last_command_seq.is_some()),
        after_intruder.last_command_seq,
        after_intruder.position_m
    );
    assert_eq!(after_intruder.last_command_seq, None, "a command from the camera's login reached the arm");
    assert_eq!(after_intruder.position_m, [0.0; 3]);

    // The same commands from the planner's login are obeyed.
    send_commands(&planner, &cell, 0.01, 10).await;
    let after_planner = latest(&states).unwrap();
    println!("planner: 10 commands sent, last applied seq {:?}, position {:?}", after_planner.last_command_seq, after_planner.position_m);
    assert!(after_planner.position_m[0] > 0.0, "the planner's commands did not move the arm");

    let _ = stop.send(());
    within("robot edge stops", node).await.unwrap().unwrap();
    for s in [viewer, planner, intruder, robot_session] {
        let _ = within("close", s.close()).await;
    }
    acl.stop().await;
}

/// The sim's keys carry a verbatim chunk (`@sim`), which `**` in an access rule does not
/// match: the router config names them apart, so that a camera edge behind it receives
/// the robot edge's world, and only the robot's login may publish it.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_sim_world_passes_the_router_from_the_robot_login_only() {
    let acl = AclRouter::start("aclsim").await;
    let robot = acl.login("robot").await;
    let camera = acl.login("camera").await;
    let viewer = acl.login("viewer").await;
    let key = keys::world(&acl.cell).unwrap();
    // The viewer listens as the camera edge would (a session's own puts reach its own
    // subscribers without the router, so the forger cannot be the listener).
    let worlds = within("subscribe to the world", viewer.declare_subscriber(&key)).await.unwrap();
    tokio::time::sleep(Duration::from_millis(300)).await;

    within("the camera's forged world", camera.put(&key, b"from the camera".to_vec())).await.unwrap();
    within("the robot's world", robot.put(&key, b"from the robot".to_vec())).await.unwrap();
    let got = within("the world reaches the viewer", worlds.recv_async()).await.unwrap();
    assert_eq!(got.payload().to_bytes().as_ref(), b"from the robot", "the first world to arrive must be the robot's");
    tokio::time::sleep(Duration::from_millis(300)).await;
    assert!(worlds.drain().next().is_none(), "a world put by the camera's login got through");

    for s in [viewer, camera, robot] {
        let _ = within("close", s.close()).await;
    }
    acl.stop().await;
}
