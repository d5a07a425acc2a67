//! `shapeservo doctor` on a cell behind the shipped access-controlled router, whose nodes
//! publish at 20 Hz and whose planner's clock runs a second ahead, and on an open network
//! with no nodes: each check gives its verdict and figure.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::time::Duration;

use shapeservo_deploy::doctor::{self, Expectations, Verdict};
use shapeservo_protocol::keys::{self, Role};
use shapeservo_protocol::{CameraId, NodeId, RobotId, encode, now_ns, samples};
use shapeservo_tests::routers::{Authentication, ShippedRouter};
use shapeservo_tests::{linked_pair, within};

fn verdict<'a>(report: &'a doctor::Report, check: &str) -> &'a doctor::Check {
    report.checks.iter().find(|c| c.check == check).unwrap_or_else(|| panic!("no check {check:?} in {}", report.table()))
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_doctor_reports_nodes_rates_clocks_access_control_robot_and_camera() {
    let router = ShippedRouter::start(Authentication::Logins, "doctor").await;
    let cell = router.cell.clone();
    let (camera, robot, planner) = (router.session("camera").await, router.session("robot").await, router.session("planner").await);
    let mut tokens = Vec::new();
    for (session, role, node) in [(&camera, Role::Camera, "edge-camera"), (&robot, Role::Robot, "edge-robot"), (&planner, Role::Planner, "planner")] {
        let key = keys::alive(&cell, role, &NodeId::new(node).unwrap()).unwrap();
        tokens.push(within("declare a token", session.liveliness().declare_token(key)).await.unwrap());
    }
    // The nodes' traffic at 20 Hz; the planner's clock is a second ahead of the others'.
    let publishing = {
        let cell = cell.clone();
        tokio::spawn(async move {
            let observation_key = keys::observation(&cell, &CameraId::new("d455").unwrap()).unwrap();
            let state_key = keys::robot_state(&cell, &RobotId::new("ur5").unwrap()).unwrap();
            let command_key = keys::command(&cell).unwrap();
            let mut pace = tokio::time::interval(Duration::from_millis(50));
            for seq in 0u64.. {
                pace.tick().await;
                let mut obs = samples::observation(32, 6);
                (obs.header.seq, obs.header.stamp_ns) = (seq, now_ns());
                let mut state = samples::robot_state();
                (state.header.seq, state.header.stamp_ns) = (seq, now_ns());
                let mut command = samples::velocity_command();
                (command.header.seq, command.header.stamp_ns) = (seq, now_ns() + 1_000_000_000);
                camera.put(&observation_key, encode(&obs).unwrap()).await.unwrap();
                robot.put(&state_key, encode(&state).unwrap()).await.unwrap();
                planner.put(&command_key, encode(&command).unwrap()).await.unwrap();
            }
        })
    };
    // The doctor with the viewer's login, which may put nothing.
    let (viewer, probe) = (router.session("viewer").await, router.session("viewer").await);
    let expect = Expectations { window: Duration::from_millis(1500), ..Expectations::default() };
    let report = doctor::examine(&viewer, Some(&probe), &cell, &expect).await.unwrap();
    publishing.abort();
    println!("{}", report.table());
    for role in ["camera", "robot", "planner"] {
        assert_eq!(verdict(&report, &format!("node {role}")).verdict, Verdict::Pass);
    }
    let rate = verdict(&report, &format!("rate {}", keys::command(&cell).unwrap()));
    let hz: f64 = rate.figure.split(' ').next().unwrap().parse().unwrap();
    assert!(rate.verdict == Verdict::Pass && (10.0..40.0).contains(&hz), "{rate:?}");
    assert_eq!(verdict(&report, "access control").verdict, Verdict::Pass);
    // The planner's clock is a second ahead: this machine minus it is about −1 000 ms.
    let clock = verdict(&report, "clock of planner");
    assert_eq!(clock.verdict, Verdict::Warn, "{clock:?}");
    let offset: f64 = clock.figure.rsplit(' ').nth(1).unwrap().parse().unwrap();
    assert!((-1100.0..-900.0).contains(&offset), "{clock:?}");
    assert_eq!(verdict(&report, "clock of camera-d455").verdict, Verdict::Pass);
    assert_eq!(verdict(&report, "protocol of robot-ur5").verdict, Verdict::Pass);
    assert_eq!(verdict(&report, "robot ur5").verdict, Verdict::Pass);
    let camera_check = verdict(&report, "camera d455");
    assert!(camera_check.verdict == Verdict::Pass && camera_check.figure.contains("32 points"), "{camera_check:?}");
    assert!(!report.failed(), "{}", report.table());
    drop(tokens);
    router.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn on_an_open_network_with_no_nodes_the_doctor_fails_the_cell() {
    let (a, b) = linked_pair("doctor-open").await;
    let cell = shapeservo_protocol::CellId::new("doctor-open").unwrap();
    // A subscriber on the status key on the other side: an open network delivers the probe.
    let expect = Expectations { window: Duration::from_millis(500), ..Expectations::default() };
    let report = doctor::examine(&a, Some(&b), &cell, &expect).await.unwrap();
    println!("{}", report.table());
    assert!(report.failed());
    assert_eq!(verdict(&report, "access control").verdict, Verdict::Fail);
    assert_eq!(verdict(&report, "node camera").verdict, Verdict::Fail);
    assert_eq!(verdict(&report, "rate of commands").verdict, Verdict::Fail);
    assert_eq!(verdict(&report, "robot").verdict, Verdict::Fail);
}
