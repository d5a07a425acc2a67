//! Config files: the shipped example parses, and every kind of bad value is
//! refused with a message naming it.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use shapeservo_edge_robot::{DriverConfig, EdgeConfig, NodeConfig, NodeDriver, RobotDriver, RobotError};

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

const NODE_SIM_EXAMPLE: &str = include_str!("../config/edge-robot.node.sim.json");
const NODE_UR_EXAMPLE: &str = include_str!("../config/edge-robot.node.ur.json");

#[test]
fn shipped_node_examples_are_valid() {
    let sim = NodeConfig::from_json_str(NODE_SIM_EXAMPLE).unwrap();
    assert_eq!(sim.rate_hz, 10.0);
    assert_eq!(sim.allowed_planner.as_ref().map(|p| p.as_str()), Some("planner"));
    assert_eq!(sim.effective_safety().allowed_sender.as_deref(), Some("planner"));
    assert!(matches!(sim.driver, DriverConfig::Sim { object: Some(_), scenario_file: None }));
    // The sim example builds its world, and its gripper starts inside the governor's box.
    let mut driver = NodeDriver::build(&sim.driver, None).unwrap();
    let r = driver.read_position().unwrap();
    assert!(sim.safety.workspace.contains(&r, 0.0), "{r:?}");

    let ur = NodeConfig::from_json_str(NODE_UR_EXAMPLE).unwrap();
    assert_eq!(ur.robot.as_str(), "ur5");
    assert!(matches!(ur.driver, DriverConfig::UrRtde(_)));
}

/// Every node config the repo ships says who may command the arm and who may release its
/// emergency stop: with either left out, any session on the cell could do it.
#[test]
fn every_shipped_node_config_names_its_planner_and_its_operator() {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("config");
    let mut checked = 0;
    for entry in std::fs::read_dir(&dir).unwrap() {
        let path = entry.unwrap().path();
        let name = path.file_name().unwrap().to_string_lossy().into_owned();
        if !(name.starts_with("edge-robot.node.") && name.ends_with(".json")) {
            continue;
        }
        let config = NodeConfig::from_file(&path).unwrap();
        assert!(config.allowed_planner.is_some(), "{name} lets any sender command the arm");
        assert!(config.allowed_operator.is_some(), "{name} lets any sender release the emergency stop");
        checked += 1;
    }
    assert!(checked >= 2, "found {checked} node configs in {}", dir.display());
}

fn node_with(edit: impl FnOnce(&mut serde_json::Value)) -> Result<NodeConfig, RobotError> {
    let mut v: serde_json::Value = serde_json::from_str(NODE_SIM_EXAMPLE).unwrap();
    edit(&mut v);
    NodeConfig::from_json_str(&v.to_string())
}

fn node_invalid(edit: impl FnOnce(&mut serde_json::Value), needle: &str) {
    match node_with(edit) {
        Ok(c) => panic!("accepted an invalid node config: {c:?}"),
        Err(e) => assert!(e.to_string().contains(needle), "error `{e}` does not mention `{needle}`"),
    }
}

#[test]
fn node_config_defaults_apply() {
    let c = node_with(|v| {
        let o = v.as_object_mut().unwrap();
        for k in ["robot", "node_id", "rate_hz", "allowed_planner", "allowed_operator"] {
            o.remove(k);
        }
    })
    .unwrap();
    assert_eq!(c.robot.as_str(), "robot");
    assert_eq!(c.node_id.as_str(), "edge-robot");
    assert_eq!(c.rate_hz, 10.0);
    assert_eq!(c.allowed_planner, None);
    assert_eq!(c.effective_safety().allowed_sender, None);
}

#[test]
fn invalid_node_configs_are_refused() {
    node_invalid(|v| v["rate_hz"] = 20.0.into(), "does not match safety.tick_period_s");
    node_invalid(|v| v["rate_hz"] = 0.0.into(), "rate_hz");
    node_invalid(|v| v["rate_hz"] = (-5.0).into(), "rate_hz");
    node_invalid(|v| v["robot"] = "a/b".into(), "robot id");
    node_invalid(|v| v["node_id"] = "".into(), "node id");
    node_invalid(|v| v["allowed_planner"] = "plan*".into(), "node id");
    node_invalid(|v| v["speed"] = 1.into(), "unknown field");
    node_invalid(|v| v["safety"]["allowed_sender"] = "other".into(), "disagree");
    node_invalid(|v| v["driver"] = serde_json::json!({"kind": "sim", "objekt": "cable"}), "unknown field");
    node_invalid(|v| v["safety"]["watchdog_period_s"] = 0.01.into(), "watchdog");
    // Agreeing duplicates are fine.
    node_with(|v| v["safety"]["allowed_sender"] = "planner".into()).unwrap();
}

#[test]
fn sim_driver_needs_a_scenario_and_reads_files() {
    let c = node_with(|v| v["driver"] = serde_json::json!({"kind": "sim"})).unwrap();
    let err = NodeDriver::build(&c.driver, None).unwrap_err();
    assert!(err.to_string().contains("needs a scenario"), "{err}");
    let missing = std::path::Path::new("/nonexistent/scenario.json");
    assert!(matches!(NodeDriver::build(&c.driver, Some(missing)), Err(RobotError::ReadFile { .. })));
    // A scenario file written by the sim crate is read back.
    let dir = std::env::temp_dir().join(format!("edge-robot-scenario-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("plate.json");
    let scenario = shapeservo_sim::Scenario::default_for(shapeservo_sim::ObjectKind::Plate);
    std::fs::write(&path, scenario.to_json_string().unwrap()).unwrap();
    let driver = NodeDriver::build(&c.driver, Some(&path)).unwrap();
    assert!(matches!(driver, NodeDriver::Sim(_)));
    std::fs::remove_dir_all(&dir).unwrap();
}
