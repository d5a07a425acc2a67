//! Bringing a UR arm up from software against a fake controller written apart from the
//! client (`fake_controller`): power on, brake release, the URScript program over the
//! secondary interface, and the refusals a lab meets (local control, a protective stop,
//! something that is not a Dashboard Server).
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::time::Duration;

use shapeservo_edge_robot::fake_controller::{FakeController, FakeState};
use shapeservo_edge_robot::rtde::dashboard::{self, Dashboard, UrPorts};
use shapeservo_edge_robot::rtde::urscript::{ProgramSettings, speedl_program};

const TIMEOUT: Duration = Duration::from_secs(5);
const POLL: Duration = Duration::from_millis(1);

fn ports(fake: &FakeController) -> UrPorts {
    UrPorts { dashboard: fake.dashboard_port, secondary: fake.secondary_port }
}

#[test]
fn bringup_powers_on_releases_the_brakes_and_starts_the_program() {
    let fake = FakeController::start(FakeState::default()).unwrap();
    let program = speedl_program(&ProgramSettings::default()).unwrap();
    let done = dashboard::bringup("127.0.0.1", ports(&fake), &program, false, TIMEOUT, POLL).unwrap();
    assert!(done.status.ready(), "{done:?}");
    assert!(done.status.program_state.starts_with("PLAYING shapeservo"), "{done:?}");
    let state = fake.state();
    let sent = dashboard::secondary_text(&program).unwrap();
    assert_eq!(state.programs, std::slice::from_ref(&sent), "the controller received the program's def block");
    assert!(sent.starts_with("def shapeservo_speedl():") && !sent.contains("\nshapeservo_speedl()"), "{sent}");
    // Power on is waited for (IDLE) before the brakes are released.
    let commands = state.commands.join("|");
    let power = commands.find("power on").unwrap();
    let brakes = commands.find("brake release").unwrap();
    assert!(power < brakes && commands[power..brakes].contains("robotmode"), "{commands}");
    assert_eq!(done.steps.iter().filter(|s| s.starts_with("powered on") || s.starts_with("brakes released")).count(), 2, "{:?}", done.steps);

    // Already running: no power cycle, just the program.
    let again = dashboard::bringup("127.0.0.1", ports(&fake), &program, false, TIMEOUT, POLL).unwrap();
    assert!(!again.steps.iter().any(|s| s.starts_with("powered on")), "{:?}", again.steps);
    assert!(again.steps.iter().any(|s| s.starts_with("stopped the running program")), "{:?}", again.steps);
    assert_eq!(fake.state().programs.len(), 2);
}

#[test]
fn a_protective_stop_is_unlocked_only_when_asked() {
    let stopped = FakeState { robot_mode: "RUNNING", safety_status: "PROTECTIVE_STOP", ..FakeState::default() };
    let fake = FakeController::start(stopped.clone()).unwrap();
    let program = speedl_program(&ProgramSettings::default()).unwrap();
    let err = dashboard::bringup("127.0.0.1", ports(&fake), &program, false, TIMEOUT, POLL).unwrap_err();
    assert!(err.to_string().contains("PROTECTIVE_STOP") && err.to_string().contains("--unlock-protective-stop"), "{err}");
    assert!(fake.state().programs.is_empty(), "no program while stopped");
    let done = dashboard::bringup("127.0.0.1", ports(&fake), &program, true, TIMEOUT, POLL).unwrap();
    assert!(done.status.ready(), "{done:?}");
    // The popup is closed first: the controller refuses the unlock otherwise.
    let commands = fake.state().commands.join("|");
    assert!(commands.find("close safety popup").unwrap() < commands.find("unlock protective stop").unwrap(), "{commands}");
}

#[test]
fn local_control_an_emergency_stop_or_another_server_are_refused_with_the_reason() {
    let program = speedl_program(&ProgramSettings::default()).unwrap();
    let local = FakeController::start(FakeState { remote_control: false, ..FakeState::default() }).unwrap();
    let err = dashboard::bringup("127.0.0.1", ports(&local), &program, true, TIMEOUT, POLL).unwrap_err();
    assert!(err.to_string().contains("remote control"), "{err}");
    assert!(!local.state().commands.iter().any(|c| c == "power on"));

    let estop = FakeController::start(FakeState { safety_status: "ROBOT_EMERGENCY_STOP", ..FakeState::default() }).unwrap();
    let err = dashboard::bringup("127.0.0.1", ports(&estop), &program, true, TIMEOUT, POLL).unwrap_err();
    assert!(err.to_string().contains("ROBOT_EMERGENCY_STOP"), "{err}");

    // Something else on the port: refused on its greeting.
    let other = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let port = other.local_addr().unwrap().port();
    std::thread::spawn(move || {
        if let Ok((mut s, _)) = other.accept() {
            let _ = std::io::Write::write_all(&mut s, b"SSH-2.0-OpenSSH_9.2\n");
        }
    });
    let err = Dashboard::connect(dashboard::resolve("127.0.0.1", port).unwrap(), TIMEOUT).unwrap_err();
    assert!(err.to_string().contains("not a UR Dashboard Server"), "{err}");
}

#[test]
fn status_reads_the_controllers_state_and_a_refused_command_is_an_error() {
    let fake = FakeController::start(FakeState::default()).unwrap();
    let mut d = Dashboard::connect(dashboard::resolve("127.0.0.1", fake.dashboard_port).unwrap(), TIMEOUT).unwrap();
    let status = d.status().unwrap();
    assert_eq!((status.robot_mode.as_str(), status.safety_status.as_str(), status.remote_control), ("POWER_OFF", "NORMAL", Some(true)));
    assert!(status.version.starts_with("URSoftware 5"), "{status:?}");
    assert!(!status.ready());
    // Play with the arm powered off: the controller's refusal comes back as the error.
    let err = d.play().unwrap_err();
    assert!(err.to_string().contains("Failed to execute: play"), "{err}");
    let err = d.load("missing.urp").unwrap_err();
    assert!(err.to_string().contains("File not found"), "{err}");
    assert!(d.command("two\nlines").is_err());
}

#[test]
fn freedrive_is_a_program_that_ends_by_itself() {
    let program = dashboard::freedrive_program(30.0).unwrap();
    assert!(program.contains("freedrive_mode()") && program.contains("end_freedrive_mode()"), "{program}");
    assert!(program.contains("while t < 30.000"), "{program}");
    for bad in [0.0, -1.0, f64::NAN, 601.0] {
        assert!(dashboard::freedrive_program(bad).is_err(), "{bad}");
    }
    let fake = FakeController::start(FakeState { robot_mode: "RUNNING", ..FakeState::default() }).unwrap();
    dashboard::send_program(dashboard::resolve("127.0.0.1", fake.secondary_port).unwrap(), &program, TIMEOUT).unwrap();
    // The program arrives once the controller has read to the end of it.
    let mut d = Dashboard::connect(dashboard::resolve("127.0.0.1", fake.dashboard_port).unwrap(), TIMEOUT).unwrap();
    while !d.command("programState").unwrap().starts_with("PLAYING shapeservo_freedrive") {}
    assert_eq!(fake.state().programs, [dashboard::secondary_text(&program).unwrap()]);
    assert!(dashboard::send_program(dashboard::resolve("127.0.0.1", fake.secondary_port).unwrap(), "movej(p)", TIMEOUT).is_err());
}
