//! `shapeservo robot bringup`, `status`, `freedrive` and `teach-workspace` as a lab runs
//! them, against the fake controller's Dashboard Server and secondary interface and the
//! RTDE test server.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::io::Write;
use std::path::PathBuf;
use std::process::{Command, Stdio};
use std::time::Duration;

use shapeservo_edge_robot::fake_controller::{FakeController, FakeState};
use shapeservo_edge_robot::testing::{ControllerModel, RtdeTestServer, TestServerConfig};
use shapeservo_edge_robot::{DriverConfig, NodeConfig, WorkspaceBox};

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

/// A copy of the shipped UR node configuration in a fresh folder.
fn ur_config_copy(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("shapeservo-teach-{name}-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("ur.json");
    std::fs::copy(repo_file("edge-robot/config/edge-robot.node.ur.json"), &path).unwrap();
    path
}

/// `robot teach-workspace` on `config` against `rtde` and `fake`, with stdin piped.
fn teach(config: &std::path::Path, rtde: &RtdeTestServer, fake: &FakeController, extra: &[&str]) -> std::process::Child {
    let port = rtde.addr().port().to_string();
    let mut args = vec!["robot", "teach-workspace", "--config", config.to_str().unwrap(), "--host", "127.0.0.1", "--rtde-port", &port];
    args.extend_from_slice(extra);
    let ports = port_args(fake);
    args.extend(ports.iter().map(String::as_str));
    Command::new(env!("CARGO_BIN_EXE_shapeservo"))
        .args(&args)
        .stdin(Stdio::piped())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap()
}

/// Puts the TCP at `p` and waits until the controller has streamed it a few times.
fn hold_at(rtde: &RtdeTestServer, p: [f64; 3]) {
    rtde.move_by_hand(p);
    let sent = rtde.snapshot().data_packages_sent;
    assert!(rtde.wait_for(Duration::from_secs(5), |s| s.data_packages_sent > sent + 3), "the controller stopped streaming");
}

#[test]
fn teach_workspace_records_the_extent_reached_by_hand_and_writes_it_into_the_config() {
    let fake = FakeController::start(FakeState { robot_mode: "RUNNING", ..FakeState::default() }).unwrap();
    let rtde = RtdeTestServer::start(TestServerConfig::new(ControllerModel::ESeries, [-0.45, 0.0, 0.25])).unwrap();
    let config = ur_config_copy("extent");
    let mut child = teach(&config, &rtde, &fake, &["--seconds", "120", "--margin-m", "0.005", "--write"]);
    assert!(rtde.wait_for(Duration::from_secs(10), |s| s.started_sessions == 1), "no RTDE session started");
    // The eight corners of a 20 × 40 × 30 cm box, then back to its middle.
    for corner in 0..8 {
        let pick = |bit: usize, lo: f64, hi: f64| if corner >> bit & 1 == 1 { hi } else { lo };
        hold_at(&rtde, [pick(0, -0.55, -0.35), pick(1, -0.2, 0.2), pick(2, 0.1, 0.4)]);
    }
    hold_at(&rtde, [-0.45, 0.0, 0.25]);
    child.stdin.take().unwrap().write_all(b"\n").unwrap();
    let out = child.wait_with_output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));

    let report: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let taught = WorkspaceBox { min_m: [-0.545, -0.195, 0.105], max_m: [-0.355, 0.195, 0.395] };
    let reported: WorkspaceBox = serde_json::from_value(report["workspace"].clone()).unwrap();
    for i in 0..3 {
        assert!((reported.min_m[i] - taught.min_m[i]).abs() < 1e-9 && (reported.max_m[i] - taught.max_m[i]).abs() < 1e-9, "{report:#}");
    }
    assert!(report["positions"].as_u64().unwrap() >= 36, "{report:#}");
    // The session wrote no register: the freedrive program owns the arm.
    assert_eq!(rtde.snapshot().inputs_received, 0);
    assert!(fake.state().programs[0].contains("freedrive_mode()"), "{:?}", fake.state().programs);

    let written = NodeConfig::from_file(&config).unwrap();
    assert_eq!(written.safety.workspace, reported);
    assert!(matches!(&written.driver, DriverConfig::UrRtde(r) if r.host == "192.168.1.10"), "the rest of the file changed");
    let shipped = std::fs::read_to_string(repo_file("edge-robot/config/edge-robot.node.ur.json")).unwrap();
    let now = std::fs::read_to_string(&config).unwrap();
    let differing: Vec<_> = shipped.lines().zip(now.lines()).filter(|(a, b)| a != b).collect();
    assert_eq!(differing.len(), 1, "{differing:?}");
    assert!(differing[0].1.contains("\"workspace\": { \"min_m\": [-0.5450, -0.1950, 0.1050]"), "{differing:?}");
}

#[test]
fn teach_workspace_refuses_an_arm_that_was_not_moved_and_leaves_the_config_as_it_was() {
    let fake = FakeController::start(FakeState { robot_mode: "RUNNING", ..FakeState::default() }).unwrap();
    let rtde = RtdeTestServer::start(TestServerConfig::new(ControllerModel::Cb3, [-0.45, 0.0, 0.25])).unwrap();
    let config = ur_config_copy("still");
    let before = std::fs::read_to_string(&config).unwrap();
    let mut child = teach(&config, &rtde, &fake, &["--no-freedrive", "--write"]);
    assert!(rtde.wait_for(Duration::from_secs(10), |s| s.started_sessions == 1), "no RTDE session started");
    // Moved along x and y only: z spans nothing.
    hold_at(&rtde, [-0.55, -0.2, 0.25]);
    hold_at(&rtde, [-0.35, 0.2, 0.25]);
    child.stdin.take().unwrap().write_all(b"\n").unwrap();
    let out = child.wait_with_output().unwrap();
    assert!(!out.status.success());
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("moved 0.0 mm along z"), "{stderr}");
    assert_eq!(std::fs::read_to_string(&config).unwrap(), before);
    assert!(fake.state().programs.is_empty(), "--no-freedrive sent a program");
}
