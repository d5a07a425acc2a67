//! `shapeservo demo --in-process`: a [`Cell`] on the simulated cable (its virtual D455, the
//! camera edge's extraction, fusion and features, the planner's control core, and the robot
//! edge's governor in front of the sim), with a scripted occlusion. No Zenoh and no SPN:
//! hidden points are filled from the last fused shape (hold), and the planner dead-reckons
//! on Ĵ while the fill is stale.

use std::io::Write;
use std::path::{Path, PathBuf};

use anyhow::Context;
use nalgebra::Vector3;
use shapeservo_cell::{Cell, CellConfig, Hold, OccluderSchedule, demonstrate};
use shapeservo_planner::Phase;
use shapeservo_protocol::FilledFrom;
use shapeservo_sim::{ObjectKind, Scenario};

/// Control period, s (the paper's 10 Hz).
pub const PERIOD_S: f64 = shapeservo_cell::CONTROL_PERIOD_S;

/// What to run.
#[derive(Debug, Clone)]
pub struct DemoConfig {
    /// Where the run log goes (created).
    pub out_dir: PathBuf,
    /// Give up after this many ticks.
    pub max_ticks: u64,
    /// The occluder covers part of the cable during these servo ticks.
    pub occlusion_servo_ticks: std::ops::Range<u64>,
    /// Gripper offset of the demonstrated target, m.
    pub target_offset_m: Vector3<f64>,
    /// Bound the planner's Jacobian update and MPC solve by wall time as a real cell
    /// does (true), or by iterations only, so that the run does not depend on how busy
    /// the machine is (false; as the experiments run).
    pub wall_time_limits: bool,
}

impl Default for DemoConfig {
    fn default() -> Self {
        Self {
            out_dir: PathBuf::from("runs/demo"),
            max_ticks: 400,
            occlusion_servo_ticks: 10..25,
            target_offset_m: Vector3::new(-0.04, 0.03, -0.03),
            wall_time_limits: true,
        }
    }
}

/// One tick, for progress display.
#[derive(Debug, Clone, PartialEq)]
pub struct TickLine {
    pub tick: u64,
    pub phase: Phase,
    pub error: Option<f64>,
    pub filled_from: &'static str,
    pub visible_fraction: f64,
    pub fallback: bool,
}

/// The end of a run.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct DemoSummary {
    pub converged: bool,
    pub ticks: u64,
    pub initial_error: f64,
    pub final_error: f64,
    pub threshold: f64,
    pub occluded_ticks: u64,
    pub hold_ticks: u64,
    pub fallback_ticks: u64,
    pub unusable_frames: u64,
    /// Ticks on which the governor changed the planner's command.
    pub governed_ticks: u64,
    pub workspace_violations: u64,
    pub run_log: PathBuf,
}

/// Runs the demo, calling `progress` once per tick.
pub fn run(config: &DemoConfig, mut progress: impl FnMut(&TickLine)) -> anyhow::Result<DemoSummary> {
    std::fs::create_dir_all(&config.out_dir)
        .with_context(|| format!("cannot create {}", config.out_dir.display()))?;
    let run_log = config.out_dir.join("run.jsonl");
    let mut log = std::io::BufWriter::new(
        std::fs::File::create(&run_log).with_context(|| format!("cannot create {}", run_log.display()))?,
    );

    let mut scenario = Scenario::default_for(ObjectKind::Cable);
    // The demo places its own occluder.
    scenario.occluder.schedule = shapeservo_sim::OccluderSchedule::Off;
    let camera = shapeservo_edge_camera::node::NodeConfig::for_sim(&scenario);
    let demo = demonstrate(&scenario, &camera, config.target_offset_m, PERIOD_S)?;
    let initial_error = demo.initial_error();
    let threshold = 0.05 * initial_error;
    let window = &config.occlusion_servo_ticks;
    let occluder = (!window.is_empty()).then(|| OccluderSchedule::fixed(window.clone(), 0.55, 0.075, 0.4));
    let mut planner = shapeservo_cell::config::planner(PERIOD_S, threshold, shapeservo_cell::config::planner_workspace(&scenario));
    if !config.wall_time_limits {
        planner.mpc.solver_time_limit_s = None;
        if let shapeservo_planner::config::EstimatorConfig::Rtm(rtm) = &mut planner.estimator {
            rtm.max_solve_time_s = None;
        }
    }
    let cell_config = CellConfig {
        safety: shapeservo_cell::config::safety(&scenario, PERIOD_S),
        planner,
        camera,
        sim: scenario.clone(),
        occluder,
        occluder_phase: 0.0,
    };
    let mut cell = Cell::new(cell_config, demo.target.features.clone(), Box::new(Hold))?;

    let mut summary = DemoSummary {
        converged: false,
        ticks: 0,
        initial_error,
        final_error: initial_error,
        threshold,
        occluded_ticks: 0,
        hold_ticks: 0,
        fallback_ticks: 0,
        unusable_frames: 0,
        governed_ticks: 0,
        workspace_violations: 0,
        run_log: run_log.clone(),
    };
    let g = &scenario.gripper;
    for k in 0..config.max_ticks {
        let tick = cell.tick()?;
        serde_json::to_writer(&mut log, &tick.planner.log).context("writing the run log")?;
        log.write_all(b"\n")?;
        summary.ticks = k + 1;
        let usable = tick.observation.as_ref().filter(|o| o.usable);
        let filled_from = usable.map_or(&FilledFrom::Hold, |o| &o.filled_from);
        summary.unusable_frames += u64::from(usable.is_none());
        summary.hold_ticks += u64::from(matches!(filled_from, FilledFrom::Hold));
        summary.fallback_ticks += u64::from(tick.planner.status.fallback);
        summary.occluded_ticks += u64::from(tick.occluded);
        summary.governed_ticks += u64::from(tick.governed());
        progress(&TickLine {
            tick: k,
            phase: tick.phase(),
            error: tick.planner.status.error_norm,
            filled_from: filled_from.label(),
            visible_fraction: tick.observation.as_ref().map_or(0.0, |o| o.visible_fraction()),
            fallback: tick.planner.status.fallback,
        });
        if let Some(fault) = &tick.world_fault {
            anyhow::bail!("the simulated world could not follow the command at tick {k}: {fault}");
        }
        if tick.phase() == Phase::Done {
            summary.converged = true;
            break;
        }
        // The sim stops the gripper at its workspace walls; touching one is a violation.
        let r = cell.world().gripper_position();
        if (0..3).any(|i| r[i] <= g.workspace_min_m[i] + 1e-9 || r[i] >= g.workspace_max_m[i] - 1e-9) {
            summary.workspace_violations += 1;
        }
    }
    log.flush()?;
    // The final error is measured on a clear view, not on a filled shape.
    if let (Some(e), _) = cell.clear_view_error()? {
        summary.final_error = e;
    }
    write_summary(&config.out_dir, &summary)?;
    Ok(summary)
}

fn write_summary(dir: &Path, summary: &DemoSummary) -> anyhow::Result<()> {
    let path = dir.join("summary.json");
    std::fs::write(&path, serde_json::to_string_pretty(summary)?)
        .with_context(|| format!("cannot write {}", path.display()))
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn the_in_process_demo_converges_through_the_held_occlusion() {
        let out = std::env::temp_dir().join(format!("shapeservo-inproc-demo-{}", std::process::id()));
        let mut lines = 0;
        // Iteration bounds only: on a loaded machine the wall-time bounds changed the run.
        let config = DemoConfig { out_dir: out.clone(), wall_time_limits: false, ..DemoConfig::default() };
        let summary = run(&config, |_| lines += 1).unwrap();
        assert!(summary.converged, "{summary:?}");
        assert!(summary.final_error <= summary.threshold, "clear-view error {} against {}", summary.final_error, summary.threshold);
        assert_eq!(summary.occluded_ticks, 15, "servo ticks 10..25 are covered");
        assert_eq!(summary.workspace_violations, 0);
        assert_eq!(lines, summary.ticks);
        assert_eq!(std::fs::read_to_string(&summary.run_log).unwrap().lines().count() as u64, summary.ticks);
        assert!(out.join("summary.json").exists());
        let _ = std::fs::remove_dir_all(&out);
    }
}
