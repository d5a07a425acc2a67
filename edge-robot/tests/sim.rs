//! The node core driving the simulated world.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

mod common;

use common::cmd;
use nalgebra::Vector3;
use shapeservo_edge_robot::{RobotDriver, RobotEdge, RobotError, SafetyConfig, SimDriver, WorkspaceBox};
use shapeservo_sim::{ObjectKind, Scenario};

fn safety_inside(scenario: &Scenario) -> SafetyConfig {
    let g = &scenario.gripper;
    // The governor's box sits 1 cm inside the world's wall.
    let min_m = [0, 1, 2].map(|i| g.workspace_min_m[i] + 0.01);
    let max_m = [0, 1, 2].map(|i| g.workspace_max_m[i] - 0.01);
    SafetyConfig::paper_defaults(WorkspaceBox { min_m, max_m })
}

#[test]
fn governed_commands_move_the_simulated_gripper_and_stay_in_the_box() {
    let scenario = Scenario::default_for(ObjectKind::Plate);
    let safety = safety_inside(&scenario);
    let workspace = safety.workspace;
    let mut node = RobotEdge::new(SimDriver::from_scenario(&scenario).unwrap(), safety).unwrap();
    let r0 = node.driver_mut().read_position().unwrap();
    for k in 0..30u64 {
        let now = k as f64 * 0.1;
        let status = node.tick(now, Some(&cmd(k, [0.5, 0.0, 0.0], now + 1.0)));
        assert!(status.driver_fault.is_none(), "{:?}", status.driver_fault);
    }
    let r = node.driver_mut().read_position().unwrap();
    // Saturated at 0.01 m/s with a 0.1 s ramp: about 0.029 m in 3 s.
    assert!(r.x - r0.x > 0.02 && r.x - r0.x <= 0.03 + 1e-9, "moved {}", r.x - r0.x);
    assert!(workspace.contains(&r, 1e-9));
    assert!(node.driver().last_report().unwrap().workspace_violation.is_none());
}

#[test]
fn sim_errors_are_typed() {
    let scenario = Scenario::default_for(ObjectKind::Plate);
    let mut driver = SimDriver::from_scenario(&scenario).unwrap();
    let err = driver.apply_velocity(&Vector3::new(0.0, 0.0, 0.0), -1.0).unwrap_err();
    assert!(matches!(err, RobotError::Sim(_)), "{err}");
}
