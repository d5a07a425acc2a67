//! One closed-loop experiment, in-process and faster than real time: a [`Cell`] with the
//! experiment's object, method, occluder and fill, ticked until the planner converges or
//! the tick budget runs out, and the trace and metrics of that run.

use std::io::Write;
use std::path::Path;

use anyhow::Context;
use nalgebra::Vector3;
use serde::{Deserialize, Serialize};
use shapeservo_cell::metrics::{Box3, Metrics, TracePoint, compute};
use shapeservo_cell::{Cell, CellConfig, Demonstration, demonstrate};
use shapeservo_planner::config::WorkspaceBounds;
use shapeservo_planner::{Phase, PlannerConfig};
use shapeservo_protocol as protocol;
use shapeservo_sim::SplitMix;

use crate::fill::Filler;
use crate::scenario::{ExperimentScenario, Object};
use crate::setup::{PERIOD_S, camera_config};

/// Everything one run produced.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct RunResult {
    pub scenario: ExperimentScenario,
    pub metrics: Metrics,
    /// Ticks of the exploratory motion that built Ĵ_0 (not part of T_max).
    pub exploration_ticks: u64,
    /// The task box the workspace metric uses (CM3 and CM4 also constrain to it).
    pub workspace: Box3,
    /// Where the gripper started and where the demonstration put it, m.
    pub r_start_m: [f64; 3],
    pub r_target_m: [f64; 3],
    /// Mean distance from the camera's points to the sim's true curve on clear frames, m
    /// (cable and loop; none for surfaces).
    pub observation_error_m: Option<f64>,
    /// The model that filled hidden points.
    pub fill_model: String,
    /// Frames the camera edge could not process (lost, as on the node).
    pub camera_errors: u64,
    /// Why the run stopped early, when the simulated world could not follow.
    pub aborted: Option<String>,
    /// Jacobian updates applied, and how many of them stopped at the RTM's iteration
    /// bound before converging.
    #[serde(default)]
    pub estimator_updates: u64,
    #[serde(default)]
    pub estimator_limit_hits: u64,
    /// Rests on filled shapes that a seen shape then showed over the threshold.
    #[serde(default)]
    pub refuted_rests: u64,
    /// Per servo tick.
    pub trace: Vec<TracePoint>,
    /// The object's true points (camera frame) at the start, at the target and at the end.
    pub start_points: Vec<[f64; 3]>,
    pub target_points: Vec<[f64; 3]>,
    pub final_points: Vec<[f64; 3]>,
    /// The occluded frame with the fewest points seen that the predictor filled.
    pub occlusion_snapshot: Option<OcclusionSnapshot>,
}

/// One occluded frame: the truth, what the camera edge fused, and which points it saw.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct OcclusionSnapshot {
    pub servo_tick: u64,
    pub truth: Vec<[f64; 3]>,
    pub fused: Vec<[f64; 3]>,
    pub visible: Vec<bool>,
}

/// Mean over `a` of the distance to the polyline through `b` (closed when `closed`).
fn distance_to_curve(a: &[[f64; 3]], b: &[[f64; 3]], closed: bool) -> Option<f64> {
    use nalgebra::Vector3 as V;
    let v = |p: &[f64; 3]| V::new(p[0], p[1], p[2]);
    let segments = if closed { b.len() } else { b.len().saturating_sub(1) };
    if a.is_empty() || segments == 0 {
        return None;
    }
    let to_segment = |p: V<f64>, s: usize| {
        let (q0, q1) = (v(&b[s]), v(&b[(s + 1) % b.len()]));
        let d = q1 - q0;
        let t = if d.norm_squared() > 0.0 { ((p - q0).dot(&d) / d.norm_squared()).clamp(0.0, 1.0) } else { 0.0 };
        (p - (q0 + d * t)).norm()
    };
    Some(a.iter().map(|p| (0..segments).map(|s| to_segment(v(p), s)).fold(f64::INFINITY, f64::min)).sum::<f64>() / a.len() as f64)
}

fn visible_share(visible: &[bool]) -> f64 {
    visible.iter().filter(|v| **v).count() as f64 / visible.len().max(1) as f64
}

/// A seed-dependent phase in [0, 2π), so that seeds move the occluder differently.
fn phase_of(seed: u64) -> f64 {
    SplitMix::new(seed).uniform() * 2.0 * std::f64::consts::PI
}

/// The input weight Υ2 (eq. 37) in units of the task: a step at the saturation speed on
/// one axis costs as much as a feature error of this share of ‖s* − s_0‖. The paper gives
/// no value. With the planner's default (1e-4 on u in m/s, negligible next to any feature
/// error here) the MPC is deadbeat: at 1.2× the threshold CM4 still commanded 10 mm/s,
/// crossed the region under the threshold in three ticks, and two cable seeds ended 1 %
/// above it. A fixed 0.1 cured the cable (whose task is 0.15) but slowed the loop (0.036)
/// so that CM2 ended under its threshold in 1 of 5 seeds; scaled with the task, the same
/// weight suits every object.
pub const INPUT_COST_SHARE: f64 = 0.02;

/// The planner of `scenario`'s method: the cell's defaults with the method's estimator and
/// controller, the controller bounded by `workspace`, its input weight scaled with the task
/// ([`INPUT_COST_SHARE`]).
fn planner_config(scenario: &ExperimentScenario, workspace: &WorkspaceBounds, initial_error: f64) -> PlannerConfig {
    let method = scenario.method;
    let threshold = scenario.threshold_fraction * initial_error;
    let mut config = shapeservo_cell::config::planner(PERIOD_S, threshold, workspace.clone());
    config.estimator = method.estimator();
    config.mpc = method.mpc(workspace);
    if let Some(v) = scenario.controller_saturation_mps {
        config.mpc.velocity_min_mps = [-v; 3];
        config.mpc.velocity_max_mps = [v; 3];
    }
    let u_max = config.mpc.velocity_max_mps.iter().chain(&config.mpc.velocity_min_mps).fold(0.0_f64, |m, v| m.max(v.abs()));
    config.mpc.input_weight = (INPUT_COST_SHARE * initial_error / u_max).powi(2);
    config
}

/// The task box of the workspace metric: the box around the start and the demonstrated
/// target, grown by the scenario's margin.
fn task_box(scenario: &ExperimentScenario, demo: &Demonstration) -> Box3 {
    let m = scenario.workspace_margin_m;
    Box3 {
        min_m: std::array::from_fn(|i| demo.r_start_m[i].min(demo.r_target_m[i]) - m),
        max_m: std::array::from_fn(|i| demo.r_start_m[i].max(demo.r_target_m[i]) + m),
    }
}

/// Runs `scenario` with `filler`, writing its per-tick planner log to `log` when given.
pub fn run(scenario: &ExperimentScenario, filler: &Filler, log: Option<&Path>) -> anyhow::Result<RunResult> {
    run_observed(scenario, filler, log, &mut |_| Ok(()))
}

/// [`run`], showing every tick's report to `observe` as it comes (for analyses that need
/// more of a tick than the trace keeps: the fused and clear-view points, the fill's input).
pub fn run_observed(
    scenario: &ExperimentScenario,
    filler: &Filler,
    log: Option<&Path>,
    observe: &mut dyn FnMut(&shapeservo_cell::TickReport) -> anyhow::Result<()>,
) -> anyhow::Result<RunResult> {
    scenario.validate()?;
    let sim = scenario.sim_scenario()?;
    let mut camera = camera_config(scenario.object, &sim)?;
    camera.registrar.correct_hidden = scenario.boundary_correction;
    if let Some(predictions) = scenario.correct_predictions {
        camera.registrar.correct_predictions = predictions;
    }
    if let Some(length) = scenario.boundary_correction_length_m {
        camera.registrar.correction_length_m = length;
    }
    if let Some(resample) = scenario.resample_fused {
        camera.fusion.resample_fused = resample;
    }
    if let Some(keep) = scenario.keep_length {
        camera.fusion.keep_length = keep;
    }
    if let Some(anchor) = scenario.anchor_seen_ends {
        camera.fusion.anchor_seen_ends = anchor;
    }
    let demo = demonstrate(&sim, &camera, Vector3::from(scenario.target_offset()), PERIOD_S)?;
    let initial_error = demo.initial_error();
    anyhow::ensure!(initial_error > 0.0, "the demonstrated target equals the start");
    let threshold = scenario.threshold_fraction * initial_error;

    // The margin keeps the exploration's ±step around the start inside the box
    // (`ExperimentScenario::validate` asks for more than the step).
    let workspace = task_box(scenario, &demo);
    let bounds = WorkspaceBounds { min_m: workspace.min_m, max_m: workspace.max_m };
    let config = CellConfig {
        safety: shapeservo_cell::config::safety(&sim, PERIOD_S),
        planner: planner_config(scenario, &bounds, initial_error),
        camera,
        sim,
        occluder: scenario.occluder.clone(),
        occluder_phase: phase_of(scenario.seed),
    };
    let mut cell = Cell::new(config, demo.target.features.clone(), Box::new(filler))?;

    let mut writer = match log {
        Some(path) => Some(std::io::BufWriter::new(
            std::fs::File::create(path).with_context(|| format!("cannot create {}", path.display()))?,
        )),
        None => None,
    };
    let curve = matches!(scenario.object, Object::Cable | Object::Loop);
    let mut trace = Vec::new();
    let mut exploration_ticks = 0u64;
    let mut converged = false;
    let mut observation_errors = Vec::new();
    let mut camera_errors = 0u64;
    let mut snapshot: Option<OcclusionSnapshot> = None;
    let mut aborted = None;
    let mut last_true_error = initial_error;
    let max_total = scenario.max_ticks + 1_000;
    for _ in 0..max_total {
        let tick = cell.tick()?;
        observe(&tick)?;
        let truth: Vec<[f64; 3]> = tick.truth.points_camera.iter().map(|p| [p.x, p.y, p.z]).collect();
        camera_errors += u64::from(tick.observation.is_none());
        if tick.true_error.is_finite() {
            last_true_error = tick.true_error;
        }
        // Curves only: a surface's truth is a sparse grid, not a surface to measure to.
        if !tick.occluded
            && curve
            && let Some(clear) = &tick.clear_points
            && let Some(e) = distance_to_curve(clear, &truth, scenario.object == Object::Loop)
        {
            observation_errors.push(e);
        }
        if let Some(obs) = tick.observation.as_ref()
            && obs.usable
            && matches!(obs.filled_from, protocol::FilledFrom::Prediction { .. })
            && snapshot.as_ref().is_none_or(|s| obs.visible_fraction() < visible_share(&s.visible))
        {
            snapshot = Some(OcclusionSnapshot {
                servo_tick: tick.servo_tick.unwrap_or(0),
                truth: truth.clone(),
                fused: obs.points.clone(),
                visible: obs.visible.clone(),
            });
        }
        if let Some(w) = writer.as_mut() {
            serde_json::to_writer(&mut *w, &tick.planner.log).context("writing the run log")?;
            w.write_all(b"\n")?;
        }
        let (r, u, applied) = (tick.robot_position, tick.planner.command.velocity_mps, tick.applied_mps());
        // The fused shape and the clear view it is scored against.
        let against_clear = tick.observation.as_ref().filter(|o| o.usable).zip(tick.clear_points.as_ref());
        match (tick.phase(), tick.servo_tick) {
            (Phase::Failed, _) => anyhow::bail!("the exploration failed after {exploration_ticks} ticks"),
            (_, None) => exploration_ticks += 1,
            (_, Some(servo_tick)) => trace.push(TracePoint {
                tick: servo_tick,
                error: tick.planner.status.error_norm,
                true_error: last_true_error,
                r: [r.x, r.y, r.z],
                u: [u.x, u.y, u.z],
                applied: [applied.x, applied.y, applied.z],
                q3: tick.planner.status.q3,
                t1: tick.planner.log.t1,
                t2: tick.planner.log.t2,
                confirming: tick.phase() == Phase::Confirming,
                occluded: tick.occluded,
                visible_fraction: tick.observation.as_ref().map_or(0.0, |o| o.visible_fraction()),
                fallback: tick.planner.status.fallback,
                fill_error_m: against_clear.and_then(|(obs, clear)| shapeservo_cell::metrics::fill_error(&obs.points, &obs.visible, clear)),
                seen_shift_m: against_clear.and_then(|(obs, clear)| shapeservo_cell::metrics::seen_shift(&obs.points, &obs.visible, clear)),
            }),
        }
        // The world may refuse where a controller drove it (a quasi-static solve that does
        // not converge): the run ends there as not converged, and says why.
        if let Some(fault) = tick.world_fault {
            aborted = Some(format!("servo tick {}: {fault}", cell.servo_ticks()));
            break;
        }
        if tick.phase() == Phase::Done {
            converged = true;
            break;
        }
        if cell.servo_ticks() >= scenario.max_ticks {
            break;
        }
        anyhow::ensure!(exploration_ticks < 1_000, "still exploring after {exploration_ticks} ticks");
    }
    if let Some(w) = writer.as_mut() {
        w.flush()?;
    }
    // The final error on a clear view, not on a filled shape.
    let (final_error, truth) = cell.clear_view_error()?;
    let final_error = final_error.unwrap_or(last_true_error);
    let metrics = compute(&trace, threshold, converged, final_error, &workspace);
    let counters = cell.planner_counters();
    Ok(RunResult {
        scenario: scenario.clone(),
        metrics,
        exploration_ticks,
        workspace,
        r_start_m: demo.r_start_m,
        r_target_m: demo.r_target_m,
        observation_error_m: (!observation_errors.is_empty())
            .then(|| observation_errors.iter().sum::<f64>() / observation_errors.len() as f64),
        fill_model: filler.model_id().to_owned(),
        camera_errors,
        aborted,
        estimator_updates: counters.estimator_updates,
        estimator_limit_hits: counters.estimator_limit_hits,
        refuted_rests: counters.refuted_rests,
        trace,
        start_points: demo.start_points,
        target_points: demo.target_points,
        final_points: truth.points_camera.iter().map(|p| [p.x, p.y, p.z]).collect(),
        occlusion_snapshot: snapshot,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn seeds_move_the_occluder_differently() {
        let a = phase_of(1);
        let b = phase_of(2);
        assert!((0.0..2.0 * std::f64::consts::PI).contains(&a));
        assert!((a - b).abs() > 1e-3);
        assert_eq!(phase_of(1), a);
    }
}
