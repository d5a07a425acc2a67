//! The controller's URScript program as generated for the driver: the shipped file is the
//! generator's output, the registers it reads are the ones the driver writes (from the
//! configured base, inside UR's 24–47 for external clients), its nested function reads
//! no local of the enclosing program, and a driver and program on another base still
//! move the arm while a mismatched pair does not.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

mod common;

use std::time::Duration;

use common::{cmd, with_timeout};
use shapeservo_edge_robot::config::RtdeConfig;
use shapeservo_edge_robot::rtde::client::input_names;
use shapeservo_edge_robot::rtde::urscript::{speedl_program, ProgramSettings};
use shapeservo_edge_robot::rtde::UrRtdeDriver;
use shapeservo_edge_robot::testing::{ControllerModel, RtdeTestServer, TestServerConfig};
use shapeservo_edge_robot::{Clock, MonotonicClock, RobotEdge};

/// The numbers inside `call(` … `)` everywhere in `program`.
fn call_arguments(program: &str, call: &str) -> Vec<usize> {
    program
        .split(&format!("{call}("))
        .skip(1)
        .map(|rest| rest.split(')').next().unwrap().trim().parse().unwrap())
        .collect()
}

#[test]
fn the_shipped_program_is_the_generated_one() {
    let shipped = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/urscript/shapeservo_speedl.script")).unwrap();
    assert_eq!(shipped, speedl_program(&ProgramSettings::default()).unwrap(), "regenerate urscript/shapeservo_speedl.script");
}

#[test]
fn the_program_reads_the_registers_the_driver_writes() {
    for base in [24, 30, 42] {
        let program = speedl_program(&ProgramSettings { input_register_base: base, ..ProgramSettings::default() }).unwrap();
        assert!(!program.contains("{{"), "a placeholder is left");
        let names = input_names(base);
        let doubles = call_arguments(&program, "read_input_float_register");
        assert_eq!(doubles, [base, base + 1, base + 2]);
        for i in doubles {
            assert!(names.contains(&format!("input_double_register_{i}")), "{i} not in {names:?}");
        }
        assert_eq!(call_arguments(&program, "read_input_integer_register"), [base]);
        assert_eq!(names[6], format!("input_int_register_{base}"));
        // The controller's watchdog watches the heartbeat register.
        assert!(program.contains(&format!("rtde_set_watchdog(\"input_int_register_{base}\", 5.0, \"stop\")")), "{program}");
        assert!(!program.lines().any(|l| l.trim_start().starts_with("# rtde_set_watchdog")));
    }
    // Registers below 24 are the fieldbus's; above 42 the twist would run past 47.
    for base in [0, 5, 23, 43] {
        let error = speedl_program(&ProgramSettings { input_register_base: base, ..ProgramSettings::default() }).unwrap_err();
        assert!(error.to_string().contains("fieldbus"), "{error}");
        let mut config = RtdeConfig::new("ur");
        config.input_register_base = base;
        assert!(config.validate().is_err());
    }
    assert!(speedl_program(&ProgramSettings { heartbeat_timeout_s: f64::NAN, ..ProgramSettings::default() }).is_err());
}

/// URScript's nested functions see their arguments, their own assignments and globals,
/// not the enclosing function's locals: every name a nested `def` reads must be one of
/// its own (or a built-in).
#[test]
fn a_nested_function_reads_no_local_of_the_program() {
    const BUILTINS: [&str; 10] = ["return", "end", "if", "else", "and", "or", "not", "norm", "True", "False"];
    let program = speedl_program(&ProgramSettings::default()).unwrap();
    let lines: Vec<&str> = program.lines().map(|l| l.split('#').next().unwrap()).collect();
    let mut nested = 0;
    for (i, line) in lines.iter().enumerate() {
        let indent = line.len() - line.trim_start().len();
        let Some(signature) = line.trim_start().strip_prefix("def ") else { continue };
        if indent == 0 {
            continue;
        }
        nested += 1;
        let params: Vec<String> = signature
            .split_once('(')
            .and_then(|(_, rest)| rest.split_once(')'))
            .map(|(args, _)| args.split(',').map(|a| a.trim().to_owned()).filter(|a| !a.is_empty()).collect())
            .unwrap();
        let body: Vec<&str> = lines[i + 1..]
            .iter()
            .take_while(|l| !(l.trim() == "end" && l.len() - l.trim_start().len() == indent))
            .copied()
            .collect();
        let assigned: Vec<String> =
            body.iter().filter_map(|l| l.split_once('=').filter(|(_, r)| !r.starts_with('=')).map(|(n, _)| n.trim().to_owned())).collect();
        for word in body.iter().flat_map(|l| l.split(|c: char| !(c.is_alphanumeric() || c == '_'))) {
            if word.is_empty() || word.chars().next().unwrap().is_ascii_digit() {
                continue;
            }
            let known = params.iter().any(|p| p == word) || assigned.iter().any(|a| a == word) || BUILTINS.contains(&word);
            assert!(known, "the nested function `{}` reads `{word}`, a local of the enclosing program", signature.trim());
        }
    }
    assert!(nested > 0, "no nested function was checked");
}

fn moved_with(driver_base: usize, program_base: usize) -> f64 {
    let start = [-0.4, 0.1, 0.3];
    let mut server_config = TestServerConfig::new(ControllerModel::ESeries, start);
    server_config.input_register_base = program_base;
    let server = RtdeTestServer::start(server_config).unwrap();
    let mut config = server.rtde_config();
    config.input_register_base = driver_base;
    let driver = UrRtdeDriver::connect(config, MonotonicClock::new()).unwrap();
    let mut node = RobotEdge::new(driver, common::emulated_ur_safety()).unwrap();
    let clock = MonotonicClock::new();
    for k in 0..15 {
        let now = clock.now_s();
        let _ = node.tick(now, Some(&cmd(k, [0.05, 0.0, 0.0], now + 1.0)));
        let sent = server.snapshot().data_packages_sent;
        assert!(server.wait_for(Duration::from_secs(5), |s| s.data_packages_sent >= sent + 10));
    }
    server.snapshot().tcp_m[0] - start[0]
}

#[test]
fn a_driver_and_program_on_another_base_move_the_arm_and_a_mismatched_pair_does_not() {
    with_timeout(Duration::from_secs(20), || {
        let moved = moved_with(30, 30);
        assert!(moved > 0.005, "base 30 on both sides moved only {moved} m");
        let mismatched = moved_with(24, 30);
        assert!(mismatched.abs() < 1e-9, "a program reading other registers moved the arm {mismatched} m");
    });
}
