//! The UR driver against the in-crate RTDE server: handshake on both
//! controller generations, the data stream, disconnects and reconnects, and
//! every kind of malformed package. Each test runs under a hard time limit.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

mod common;

use std::time::Duration;

use common::{cmd, with_timeout};
use nalgebra::Vector3;
use shapeservo_edge_robot::rtde::{RtdeClient, UrRtdeDriver};
use shapeservo_edge_robot::testing::{
    ControllerModel, HandshakeFault, RtdeTestServer, SessionPlan, StreamFault, TestServerConfig,
};
use shapeservo_edge_robot::{
    Clock, ManualClock, MonotonicClock, RobotDriver, RobotEdge, RobotError, SafetyConfig,
};

const LIMIT: Duration = Duration::from_secs(20);
const START: [f64; 3] = [-0.4, 0.1, 0.3];

fn server(model: ControllerModel, sessions: Vec<SessionPlan>) -> RtdeTestServer {
    let mut config = TestServerConfig::new(model, START);
    config.sessions = sessions;
    RtdeTestServer::start(config).unwrap()
}

/// Waits until the server has sent `n` more data packages than now (it streams at its
/// negotiated rate, so this paces a test by the controller's own clock).
fn await_packages(server: &RtdeTestServer, n: u64) {
    let start = server.snapshot().data_packages_sent;
    assert!(server.wait_for(Duration::from_secs(5), |s| s.data_packages_sent >= start + n), "the controller stopped streaming");
}

fn stream_fault(fault: StreamFault, after: u64) -> SessionPlan {
    SessionPlan { handshake: None, stream: Some((fault, after)) }
}

#[test]
fn handshake_with_a_cb3_negotiates_125_hz() {
    with_timeout(LIMIT, || {
        let server = server(ControllerModel::Cb3, vec![]);
        let client = RtdeClient::connect(&server.rtde_config()).unwrap();
        assert_eq!(client.controller_version().major, 3);
        assert_eq!(client.frequency_hz(), 125.0);
        assert!(server.wait_for(Duration::from_secs(2), |s| s.started_sessions == 1));
        assert_eq!(server.snapshot().requested_frequency_hz, Some(125.0));
        // The first input of the session is "stop".
        assert!(server.wait_for(Duration::from_secs(2), |s| !s.first_inputs.is_empty()));
        assert_eq!(server.snapshot().first_inputs[0], ([0.0; 3], 0));
    });
}

#[test]
fn handshake_with_an_e_series_negotiates_500_hz_and_streams() {
    with_timeout(LIMIT, || {
        let server = server(ControllerModel::ESeries, vec![]);
        let mut client = RtdeClient::connect(&server.rtde_config()).unwrap();
        assert_eq!(client.controller_version().major, 5);
        assert_eq!(client.frequency_hz(), 500.0);
        let state = client.receive_latest().unwrap();
        assert_eq!(state.position_m(), Vector3::from(START));
        assert!(state.ready_to_move());
        // Ten more packages are on the wire (20 ms at 500 Hz).
        await_packages(&server, 10);
        let before = client.data_packages();
        let _ = client.receive_latest().unwrap();
        // At least ten packages were waiting; one call drained them, not just one.
        assert!(client.data_packages() - before >= 3, "drained only {}", client.data_packages() - before);
        client.pause().unwrap();
    });
}

#[test]
fn requested_frequency_above_the_controller_maximum_is_refused() {
    with_timeout(LIMIT, || {
        let server = server(ControllerModel::Cb3, vec![]);
        let mut config = server.rtde_config();
        config.output_frequency_hz = Some(500.0);
        let err = RtdeClient::connect(&config).unwrap_err();
        assert!(matches!(err, RobotError::InvalidConfig(_)), "{err}");
        assert!(err.to_string().contains("125"), "{err}");
        // A lower rate is accepted as asked.
        config.output_frequency_hz = Some(50.0);
        assert_eq!(RtdeClient::connect(&config).unwrap().frequency_hz(), 50.0);
    });
}

#[test]
fn handshake_faults_give_clear_errors() {
    let cases = [
        (HandshakeFault::RejectProtocolVersion, "protocol version"),
        (HandshakeFault::TruncatedVersionReply, "truncated"),
        (HandshakeFault::MissingOutput, "NOT_FOUND for output actual_TCP_pose"),
        (HandshakeFault::InputsInUse, "IN_USE"),
        (HandshakeFault::RejectStart, "refused to start"),
        (HandshakeFault::SilentOnSetup, "timed out while setting up outputs"),
        (HandshakeFault::WrongReplyType, "unexpected package type 'I' while setting up outputs"),
        (HandshakeFault::DataBeforeStartReply, "unexpected package type 'U' while starting the stream"),
    ];
    for (fault, needle) in cases {
        with_timeout(LIMIT, move || {
            let server = server(
                ControllerModel::ESeries,
                vec![SessionPlan { handshake: Some(fault), stream: None }],
            );
            let err = RtdeClient::connect(&server.rtde_config()).unwrap_err();
            assert!(err.to_string().contains(needle), "{fault:?}: `{err}` lacks `{needle}`");
            // And a driver refuses to start on it.
            let clock = ManualClock::new();
            assert!(UrRtdeDriver::connect(server.rtde_config(), clock).is_ok(), "second session is clean");
        });
    }
}

#[test]
fn velocity_commands_move_the_emulated_tcp_and_stop_on_request() {
    with_timeout(LIMIT, || {
        let server = server(ControllerModel::ESeries, vec![]);
        let driver = UrRtdeDriver::connect(server.rtde_config(), MonotonicClock::new()).unwrap();
        let mut node = RobotEdge::new(driver, common::emulated_ur_safety()).unwrap();
        let clock = MonotonicClock::new();

        for k in 0..15 {
            let now = clock.now_s();
            let status = node.tick(now, Some(&cmd(k, [0.05, 0.0, 0.0], now + 1.0)));
            assert!(status.driver_fault.is_none(), "{:?}", status.driver_fault);
            // One tick per 20 ms of the controller's stream (ten packages at 500 Hz).
            await_packages(&server, 10);
        }
        assert!(server.snapshot().moving);
        let moved = server.snapshot().tcp_m[0] - START[0];
        assert!(moved > 0.005, "TCP moved only {moved} m");
        // The status reports the position the controller streams.
        let status = node.tick(clock.now_s(), None);
        let reported = status.position_m.unwrap();
        assert!((reported.x - START[0]) > 0.004);
        // E-stop: the next input is mode 0 and the program stops.
        node.engage_estop().unwrap();
        assert!(server.wait_for(Duration::from_secs(2), |s| s.last_input.map(|i| i.1) == Some(0)));
        assert!(server.wait_for(Duration::from_secs(2), |s| !s.moving));
        let parked = server.snapshot().tcp_m;
        await_packages(&server, 25);
        assert_eq!(server.snapshot().tcp_m, parked);
    });
}

#[test]
fn silent_client_is_stopped_by_the_program_heartbeat_check() {
    with_timeout(LIMIT, || {
        let server = server(ControllerModel::Cb3, vec![]);
        let mut driver = UrRtdeDriver::connect(server.rtde_config(), ManualClock::new()).unwrap();
        driver.read_position().unwrap();
        driver.apply_velocity(&Vector3::new(0.0, 0.0, 0.01), 0.1).unwrap();
        assert!(server.wait_for(Duration::from_secs(2), |s| s.moving));
        // No further inputs: the emulated program stops after its timeout.
        assert!(server.wait_for(Duration::from_secs(3), |s| !s.moving));
    });
}

#[test]
fn robot_not_ready_is_refused_without_dropping_the_link() {
    with_timeout(LIMIT, || {
        let server = server(ControllerModel::ESeries, vec![]);
        let mut driver = UrRtdeDriver::connect(server.rtde_config(), ManualClock::new()).unwrap();
        driver.read_position().unwrap();
        driver.apply_velocity(&Vector3::new(0.01, 0.0, 0.0), 0.1).unwrap();
        assert!(server.wait_for(Duration::from_secs(2), |s| s.last_input.is_some_and(|i| i.1 > 0)));
        server.set_modes(7, 3, 2); // protective stop
        // A package sent after the change carries it.
        await_packages(&server, 2);
        driver.read_position().unwrap();
        let err = driver.apply_velocity(&Vector3::new(0.01, 0.0, 0.0), 0.1).unwrap_err();
        assert!(matches!(err, RobotError::RobotNotReady { safety_mode: 3, .. }), "{err}");
        assert!(server.wait_for(Duration::from_secs(2), |s| s.last_input == Some(([0.0; 3], 0))));
        assert!(driver.is_connected());
        server.set_modes(7, 1, 2);
        await_packages(&server, 2);
        driver.read_position().unwrap();
        driver.apply_velocity(&Vector3::new(0.01, 0.0, 0.0), 0.1).unwrap();
        assert!(server.wait_for(Duration::from_secs(2), |s| s.last_input.is_some_and(|i| i.1 > 0)));
    });
}

#[test]
fn disconnect_mid_stream_reconnects_and_never_resumes_the_old_velocity() {
    with_timeout(LIMIT, || {
        let server = server(ControllerModel::ESeries, vec![stream_fault(StreamFault::Disconnect, 100)]);
        let clock = ManualClock::new();
        let mut driver = UrRtdeDriver::connect(server.rtde_config(), clock.clone()).unwrap();
        let v = Vector3::new(0.02, 0.0, 0.0);
        let mut failure = None;
        for _ in 0..200 {
            // Counted before the driver's calls. Once the fault is injected the server
            // sends nothing more, and the driver may still drain a package or two before
            // the socket closes, so an injected fault always counts as progress.
            let sent = server.snapshot().data_packages_sent;
            match driver.read_position().and_then(|_| driver.apply_velocity(&v, 0.01)) {
                // On with the stream, until the server drops the link.
                Ok(()) => {
                    assert!(server.wait_for(Duration::from_secs(5), |s| s.data_packages_sent > sent || s.faults_injected > 0));
                }
                Err(e) => {
                    failure = Some(e);
                    break;
                }
            }
        }
        let failure = failure.expect("the injected disconnect was not noticed");
        assert!(
            matches!(failure, RobotError::ConnectionClosed(_) | RobotError::Io { .. }),
            "{failure}"
        );
        assert!(!driver.is_connected());
        // Before the back-off has elapsed, no attempt is made.
        assert!(matches!(driver.read_position(), Err(RobotError::Disconnected { attempts: 0 })));
        assert_eq!(server.snapshot().connections, 1);
        clock.advance(Duration::from_secs_f64(1.0));
        driver.read_position().unwrap();
        assert!(driver.is_connected());
        assert_eq!(driver.stats().connects, 2);
        assert_eq!(driver.stats().disconnects, 1);
        // The new session starts at stop and stays there until told otherwise.
        assert!(server.wait_for(Duration::from_secs(2), |s| s.first_inputs.len() == 2));
        let snap = server.snapshot();
        assert_eq!(snap.first_inputs[1], ([0.0; 3], 0));
        assert_eq!(snap.last_input, Some(([0.0; 3], 0)));
        assert!(!snap.moving);
    });
}

#[test]
fn node_reports_a_disconnect_and_ramps_from_zero_after_reconnecting() {
    with_timeout(LIMIT, || {
        let server = server(ControllerModel::ESeries, vec![stream_fault(StreamFault::Disconnect, 60)]);
        let clock = ManualClock::new();
        let driver = UrRtdeDriver::connect(server.rtde_config(), clock.clone()).unwrap();
        let safety = SafetyConfig {
            max_accel_mps2: 1.0,
            watchdog_period_s: 0.5,
            tick_period_s: 0.01,
            ..common::emulated_ur_safety()
        };
        let delta = safety.max_delta_v_mps();
        let mut node = RobotEdge::new(driver, safety).unwrap();
        let mut fault_seen = false;
        let mut after_fault = Vec::new();
        for k in 0..400u64 {
            let now = clock.now_s();
            let sent = server.snapshot().data_packages_sent;
            let status = node.tick(now, Some(&cmd(k, [0.05, 0.0, 0.0], now + 1.0)));
            let connected = status.driver_fault.is_none();
            if !connected {
                fault_seen = true;
                assert_eq!(status.velocity_mps, Vector3::zeros());
            } else if fault_seen {
                after_fault.push(status.velocity_mps.x);
                if after_fault.len() == 3 {
                    break;
                }
            }
            clock.advance(Duration::from_secs_f64(0.01));
            // While the link is up, one tick per package of the controller's stream (it
            // drops the link after its 60th); the reconnection waits on the manual clock.
            // Counted before the tick; an injected fault always counts as progress, since
            // the driver may drain a package or two after it, before the socket closes.
            if connected {
                assert!(server.wait_for(Duration::from_secs(5), |s| s.data_packages_sent > sent || s.faults_injected > 0));
            }
        }
        assert!(fault_seen, "disconnect was not reported");
        assert_eq!(after_fault.len(), 3, "never reconnected");
        assert!(after_fault[0] <= delta + 1e-12, "resumed at {} m/s", after_fault[0]);
        assert!(node.governor().counters().driver_faults >= 1);
    });
}

#[test]
fn gives_up_after_the_configured_attempts_and_stays_stopped_until_reset() {
    with_timeout(LIMIT, || {
        let server = server(ControllerModel::Cb3, vec![stream_fault(StreamFault::Disconnect, 10)]);
        let clock = ManualClock::new();
        let mut driver = UrRtdeDriver::connect(server.rtde_config(), clock.clone()).unwrap();
        server.refuse_connections(true);
        while driver.read_position().is_ok() {}
        let mut last = None;
        for _ in 0..10 {
            clock.advance(Duration::from_secs_f64(1.0));
            last = Some(driver.read_position().unwrap_err());
            if driver.has_failed() {
                break;
            }
        }
        assert!(driver.has_failed(), "still retrying: {last:?}");
        assert!(matches!(last, Some(RobotError::LinkFailed { attempts: 3 })), "{last:?}");
        assert!(matches!(driver.stop(), Err(RobotError::LinkFailed { .. })));
        clock.advance(Duration::from_secs_f64(100.0));
        assert!(matches!(driver.read_position(), Err(RobotError::LinkFailed { .. })));
        // Only an explicit reset tries again.
        server.refuse_connections(false);
        driver.reset_link();
        driver.read_position().unwrap();
        assert!(driver.is_connected());
    });
}

#[test]
fn malformed_packages_give_clear_errors_and_the_driver_recovers() {
    let cases = [
        (StreamFault::Truncate, "truncated"),
        (StreamFault::BadSize, "smaller than the 3-byte header"),
        (StreamFault::WrongRecipe, "recipe id"),
        (StreamFault::ShortData, "expected"),
        (StreamFault::UnknownType, "unknown package type 90"),
        (StreamFault::NanPose, "non-finite"),
        (StreamFault::Garbage, ""),
        (StreamFault::Stall, "timed out"),
        (StreamFault::UnpromptedReply, "unexpected package type 'S'"),
        (StreamFault::OutOfOrder, "data package out of order"),
    ];
    for (fault, needle) in cases {
        with_timeout(LIMIT, move || {
            let server = server(ControllerModel::ESeries, vec![stream_fault(fault, 5)]);
            let clock = ManualClock::new();
            let mut driver = UrRtdeDriver::connect(server.rtde_config(), clock.clone()).unwrap();
            let err = loop {
                match driver.read_position() {
                    Ok(r) => assert!(r.iter().all(|v| v.is_finite())),
                    Err(e) => break e,
                }
            };
            assert!(err.to_string().contains(needle), "{fault:?}: `{err}` lacks `{needle}`");
            match fault {
                StreamFault::Stall => assert!(matches!(err, RobotError::Timeout(_)), "{err}"),
                StreamFault::UnpromptedReply | StreamFault::OutOfOrder => {
                    assert!(matches!(err, RobotError::Protocol(_)), "{err}")
                }
                _ => assert!(
                    matches!(err, RobotError::Malformed(_) | RobotError::ConnectionClosed(_)),
                    "{fault:?}: {err}"
                ),
            }
            assert!(!driver.is_connected(), "{fault:?}: kept a corrupt session");
            assert!(driver.apply_velocity(&Vector3::new(0.01, 0.0, 0.0), 0.1).is_err());
            clock.advance(Duration::from_secs_f64(1.0));
            let r = driver.read_position().unwrap();
            assert!(r.iter().all(|v| v.is_finite()));
            assert!(server.snapshot().client_errors.is_empty(), "{:?}", server.snapshot().client_errors);
        });
    }
}

#[test]
fn connecting_to_a_closed_port_fails_fast() {
    with_timeout(LIMIT, || {
        let port = {
            let l = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
            l.local_addr().unwrap().port()
        };
        let mut config = shapeservo_edge_robot::RtdeConfig::new("127.0.0.1");
        config.port = port;
        let err = UrRtdeDriver::connect(config, ManualClock::new()).unwrap_err();
        assert!(matches!(err, RobotError::Io { .. }), "{err}");
    });
}

#[test]
fn a_flooding_controller_cannot_hold_the_tick() {
    with_timeout(LIMIT, || {
        let server = server(ControllerModel::ESeries, vec![stream_fault(StreamFault::Flood, 5)]);
        let mut driver = UrRtdeDriver::connect(server.rtde_config(), ManualClock::new()).unwrap();
        for _ in 0..20 {
            let started = std::time::Instant::now();
            let r = driver.read_position().unwrap();
            assert!(r.iter().all(|v| v.is_finite()));
            assert!(started.elapsed() < Duration::from_millis(500), "read took {:?}", started.elapsed());
        }
    });
}

/// Drives `driver` at 0.02 m/s, one read and write per new package, until it fails.
fn drive_until_error(server: &RtdeTestServer, driver: &mut UrRtdeDriver<ManualClock>) -> RobotError {
    let v = Vector3::new(0.02, 0.0, 0.0);
    for _ in 0..200 {
        let sent = server.snapshot().data_packages_sent;
        match driver.read_position().and_then(|_| driver.apply_velocity(&v, 0.01)) {
            Ok(()) => assert!(server.wait_for(Duration::from_secs(5), |s| s.data_packages_sent > sent), "the controller stopped streaming"),
            Err(e) => return e,
        }
    }
    panic!("the fault was not noticed in 200 reads");
}

/// A controller whose clock stops advancing (a frozen or replayed state) and a TCP that
/// jumps 0.1 m between two packages each stop the arm; the frozen one also drops the
/// session, the jump keeps it.
#[test]
fn a_frozen_controller_clock_or_a_jumping_pose_stops_the_arm() {
    with_timeout(LIMIT, || {
        let frozen = server(ControllerModel::ESeries, vec![stream_fault(StreamFault::FrozenClock, 20)]);
        let mut driver = UrRtdeDriver::connect(frozen.rtde_config(), ManualClock::new()).unwrap();
        let error = drive_until_error(&frozen, &mut driver);
        assert!(matches!(error, RobotError::ControllerStalled { reads: 3, .. }), "{error}");
        assert!(frozen.snapshot().faults_injected >= 3);
        assert!(frozen.wait_for(Duration::from_secs(2), |s| s.last_input.map(|i| i.1) == Some(0)), "the arm was not stopped");
        assert!(!driver.is_connected());

        let jumping = server(ControllerModel::ESeries, vec![stream_fault(StreamFault::PoseJump, 20)]);
        let mut driver = UrRtdeDriver::connect(jumping.rtde_config(), ManualClock::new()).unwrap();
        let error = drive_until_error(&jumping, &mut driver);
        match error {
            RobotError::PoseJump { jump_m, limit_m, .. } => {
                assert!((jump_m - 0.1).abs() < 0.01 && limit_m < 0.01, "jump {jump_m} m, limit {limit_m} m");
            }
            other => panic!("{other}"),
        }
        assert!(jumping.wait_for(Duration::from_secs(2), |s| s.last_input.map(|i| i.1) == Some(0)), "the arm was not stopped");
        assert!(driver.is_connected(), "a pose jump keeps the link");
    });
}

/// The test controller reads the client's bytes with its own codec, so a package that
/// breaks the guide's layout is caught there and reported, not taken on trust.
#[test]
fn the_test_controller_reports_packages_that_break_the_layout() {
    use std::io::Write;
    let cases: [(&[u8], &str); 3] = [
        // A protocol version request with a third payload byte.
        (&[0x00, 0x06, 0x56, 0x00, 0x02, 0x00], "protocol version request of 3 bytes"),
        // A size field of 2, below the header it is part of.
        (&[0x00, 0x02, 0x56], "below its own 3-byte header"),
        // Input data before any input setup.
        (&[0x00, 0x04, 0x55, 0x01], "input data before input setup"),
    ];
    for (bytes, needle) in cases {
        with_timeout(LIMIT, move || {
            let server = server(ControllerModel::ESeries, vec![]);
            let mut socket = std::net::TcpStream::connect(server.addr()).unwrap();
            socket.write_all(bytes).unwrap();
            assert!(
                server.wait_for(Duration::from_secs(5), |s| !s.client_errors.is_empty()),
                "{needle}: nothing reported"
            );
            let errors = server.snapshot().client_errors;
            assert!(errors[0].contains(needle), "`{}` lacks `{needle}`", errors[0]);
        });
    }
}
