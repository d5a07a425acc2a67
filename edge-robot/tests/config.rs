//! Config files: the shipped example parses, and every kind of bad value is
//! refused with a message naming it.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use shapeservo_edge_robot::{DriverConfig, EdgeConfig, RobotError};

const EXAMPLE: &str = include_str!("../config/edge-robot.example.json");

fn kinematic(safety_patch: &str) -> String {
    format!(
        r#"{{
  "safety": {{
    "max_speed_mps": [0.01, 0.01, 0.01],
    "max_accel_mps2": 0.1,
    "workspace": {{ "min_m": [-0.1, -0.1, -0.1], "max_m": [0.1, 0.1, 0.1] }},
    "watchdog_period_s": 0.5,
    "tick_period_s": 0.1{safety_patch}
  }},
  "driver": {{ "kind": "kinematic", "initial_position_m": [0.0, 0.0, 0.0] }}
}}"#
    )
}

#[test]
fn shipped_example_is_valid() {
    let config = EdgeConfig::from_json_str(EXAMPLE).unwrap();
    assert_eq!(config.safety.allowed_sender.as_deref(), Some("planner"));
    match config.driver {
        DriverConfig::UrRtde(rtde) => {
            assert_eq!(rtde.port, 30004);
            assert_eq!(rtde.output_frequency_hz, None);
        }
        other => panic!("expected ur_rtde, got {other:?}"),
    }
}

#[test]
fn minimal_kinematic_config_is_valid_and_defaults_apply() {
    let config = EdgeConfig::from_json_str(&kinematic("")).unwrap();
    assert_eq!(config.safety.allowed_sender, None);
    let rtde = r#"{"safety": SAFETY, "driver": {"kind": "ur_rtde", "host": "10.0.0.2"}}"#;
    let safety = serde_json::to_string(&config.safety).unwrap();
    let config = EdgeConfig::from_json_str(&rtde.replace("SAFETY", &safety)).unwrap();
    match config.driver {
        DriverConfig::UrRtde(r) => {
            assert_eq!(r.port, 30004);
            assert_eq!(r.io_timeout_s, 0.5);
            assert_eq!(r.reconnect.max_attempts, 10);
        }
        other => panic!("expected ur_rtde, got {other:?}"),
    }
}

fn invalid(text: &str, needle: &str) {
    match EdgeConfig::from_json_str(text) {
        Ok(c) => panic!("accepted an invalid config: {c:?}"),
        Err(e) => assert!(e.to_string().contains(needle), "error `{e}` does not mention `{needle}`"),
    }
}

#[test]
fn unknown_fields_are_refused_everywhere() {
    invalid(&kinematic(r#", "max_sped_mps": 1.0"#), "unknown field");
    invalid(&kinematic("").replace(r#""max_m""#, r#""maxx_m": [1,1,1], "max_m""#), "unknown field");
    invalid(&EXAMPLE.replace(r#""port""#, r#""prot": 1, "port""#), "unknown field");
    invalid(&EXAMPLE.replace(r#""max_attempts""#, r#""tries": 1, "max_attempts""#), "unknown field");
}

#[test]
fn missing_and_mistyped_fields_are_refused() {
    invalid(&kinematic("").replace(r#""watchdog_period_s": 0.5,"#, ""), "watchdog_period_s");
    invalid(&kinematic("").replace("[0.01, 0.01, 0.01]", "[0.01, 0.01]"), "");
    invalid(&kinematic("").replace(r#""kinematic""#, r#""telepathic""#), "unknown variant");
    assert!(matches!(EdgeConfig::from_json_str("{"), Err(RobotError::ConfigParse(_))));
}

#[test]
fn out_of_range_values_are_refused() {
    invalid(&kinematic("").replace("[0.01, 0.01, 0.01]", "[0.01, -0.01, 0.01]"), "max_speed_mps[1]");
    invalid(&kinematic("").replace("[0.01, 0.01, 0.01]", "[0.01, 0.0, 0.01]"), "max_speed_mps[1]");
    invalid(&kinematic("").replace(r#""max_accel_mps2": 0.1"#, r#""max_accel_mps2": 0"#), "max_accel_mps2");
    invalid(&kinematic("").replace(r#""tick_period_s": 0.1"#, r#""tick_period_s": -1"#), "tick_period_s");
    invalid(&kinematic("").replace(r#""watchdog_period_s": 0.5"#, r#""watchdog_period_s": 0.05"#), "shorter than one tick");
    invalid(&kinematic("").replace("[0.1, 0.1, 0.1]", "[0.1, -0.1, 0.1]"), "workspace axis 1");
    invalid(&kinematic(r#", "allowed_sender": "  ""#), "allowed_sender");
    invalid(&kinematic("").replace("[0.0, 0.0, 0.0]", "[0.0, 0.5, 0.0]"), "outside the workspace");
}

#[test]
fn out_of_range_rtde_values_are_refused() {
    invalid(&EXAMPLE.replace(r#""host": "192.168.1.10""#, r#""host": """#), "host");
    invalid(&EXAMPLE.replace(r#""port": 30004"#, r#""port": 0"#), "port");
    invalid(&EXAMPLE.replace(r#""output_frequency_hz": null"#, r#""output_frequency_hz": 1000"#), "output_frequency_hz");
    invalid(&EXAMPLE.replace(r#""io_timeout_s": 0.5"#, r#""io_timeout_s": 0"#), "io_timeout_s");
    invalid(&EXAMPLE.replace(r#""max_backoff_s": 5.0"#, r#""max_backoff_s": 0.1"#), "max_backoff_s");
    invalid(&EXAMPLE.replace(r#""port": 30004"#, r#""port": 70000"#), "");
}

#[test]
fn config_round_trips_through_json() {
    let config = EdgeConfig::from_json_str(EXAMPLE).unwrap();
    let text = serde_json::to_string_pretty(&config).unwrap();
    assert_eq!(EdgeConfig::from_json_str(&text).unwrap(), config);
}
