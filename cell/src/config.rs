//! The settings a simulated cell runs with unless told otherwise, in one place: the
//! governor's limits around the sim world and the planner's defaults.

use shapeservo_edge_robot::{SafetyConfig, WorkspaceBox};
use shapeservo_planner::config::WorkspaceBounds;
use shapeservo_planner::{ExplorationConfig, PlannerConfig};
use shapeservo_protocol::limits::SATURATION_MPS;
use shapeservo_sim::Scenario;

/// How far inside the sim world's walls the governor's box lies, m.
pub const GOVERNOR_MARGIN_M: f64 = 0.003;
/// How far inside the sim world's walls the planner's box lies, m (inside the governor's,
/// so that the governor only acts when the planner errs).
pub const PLANNER_MARGIN_M: f64 = 0.005;

/// The sim world's walls shrunk by `margin_m` on every side.
pub fn inside_walls(sim: &Scenario, margin_m: f64) -> ([f64; 3], [f64; 3]) {
    let g = &sim.gripper;
    (g.workspace_min_m.map(|v| v + margin_m), g.workspace_max_m.map(|v| v - margin_m))
}

/// The robot edge's limits for a cell on `sim` ticking every `period_s`: the paper's
/// saturation per axis, rest to full speed in one tick at most, the box
/// [`GOVERNOR_MARGIN_M`] inside the world's walls, and the 0.5 s watchdog.
pub fn safety(sim: &Scenario, period_s: f64) -> SafetyConfig {
    let (min_m, max_m) = inside_walls(sim, GOVERNOR_MARGIN_M);
    SafetyConfig {
        max_speed_mps: [SATURATION_MPS; 3],
        max_accel_mps2: SATURATION_MPS / period_s,
        workspace: WorkspaceBox { min_m, max_m },
        watchdog_period_s: 0.5,
        tick_period_s: period_s,
        latency_budget_s: 0.0,
        allowed_sender: None,
    }
}

/// The planner's box for `sim`: [`PLANNER_MARGIN_M`] inside the world's walls.
pub fn planner_workspace(sim: &Scenario) -> WorkspaceBounds {
    let (min_m, max_m) = inside_walls(sim, PLANNER_MARGIN_M);
    WorkspaceBounds { min_m, max_m }
}

/// The planner's defaults for a cell: the exploratory motion for Ĵ_0, the control period,
/// commands valid for one and a half periods, done below `threshold`, and the MPC bounded
/// by `workspace`.
pub fn planner(period_s: f64, threshold: f64, workspace: WorkspaceBounds) -> PlannerConfig {
    let mut config = PlannerConfig { exploration: Some(ExplorationConfig::default()), ..PlannerConfig::default() };
    config.control.period_s = period_s;
    config.control.command_validity_s = 1.5 * period_s;
    config.control.done_threshold = threshold;
    config.mpc.workspace = Some(workspace);
    config
}
