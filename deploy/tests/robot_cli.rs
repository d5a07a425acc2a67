//! `shapeservo robot bringup`, `status` and `freedrive` as a lab runs them, against the
//! fake controller's Dashboard Server and secondary interface.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::path::PathBuf;
use std::process::Command;

use shapeservo_edge_robot::fake_controller::{FakeController, FakeState};

fn shapeservo(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_shapeservo")).args(args).output().unwrap()
}

fn repo_file(path: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..").join(path)
}

fn port_args(fake: &FakeController) -> [String; 4] {
    ["--dashboard-port".into(), fake.dashboard_port.to_string(), "--secondary-port".into(), fake.secondary_port.to_string()]
}

#[test]
fn bringup_starts_the_program_generated_for_the_robot_edges_configuration() {
    let fake = FakeController::start(FakeState::default()).unwrap();
    let config = repo_file("edge-robot/config/edge-robot.node.ur.json");
    let mut args = vec!["robot", "bringup", "--config", config.to_str().unwrap(), "--host", "127.0.0.1", "--timeout-s", "10"];
    let ports = port_args(&fake);
    args.extend(ports.iter().map(String::as_str));
    let out = shapeservo(&args);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let report: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(report["status"]["robot_mode"], "RUNNING", "{report:#}");
    // The program the controller got follows the configuration: register base 24, the
    // 0.01 m/s limit, three ticks of 0.1 s of heartbeat.
    let program = &fake.state().programs[0];
    for line in ["read_input_float_register(24)", "MAX_SPEED_MPS = 0.01\n", "HEARTBEAT_TIMEOUT_S = 0.3\n"] {
        assert!(program.contains(line), "{line} not in {program}");
    }

    let mut args = vec!["robot", "status", "--host", "127.0.0.1"];
    args.extend(ports.iter().map(String::as_str));
    let out = shapeservo(&args);
    let status: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!((status["safety_status"].as_str(), status["remote_control"].as_bool()), (Some("NORMAL"), Some(true)));
}

#[test]
fn a_configuration_without_a_ur_arm_or_a_bad_freedrive_is_refused_with_the_reason() {
    let sim = repo_file("edge-robot/config/edge-robot.node.sim.json");
    let out = shapeservo(&["robot", "bringup", "--config", sim.to_str().unwrap()]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("drives no UR arm"), "{}", String::from_utf8_lossy(&out.stderr));
    let fake = FakeController::start(FakeState { robot_mode: "RUNNING", ..FakeState::default() }).unwrap();
    let ports = port_args(&fake);
    let mut args = vec!["robot", "freedrive", "--host", "127.0.0.1", "--seconds=-3"];
    args.extend(ports.iter().map(String::as_str));
    let out = shapeservo(&args);
    assert!(!out.status.success() && String::from_utf8_lossy(&out.stderr).contains("freedrive lasts"));
    assert!(fake.state().programs.is_empty());
}
