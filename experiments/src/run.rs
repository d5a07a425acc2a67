//! One closed-loop experiment, in-process and faster than real time: the sim world and its
//! virtual D455, the camera edge's extraction and occlusion-aware fusion, the shape
//! predictor filling what the occluder hides, and the planner's control core, with a
//! manual clock that advances one control period per tick.

use std::io::Write;
use std::path::Path;
use std::time::Duration;

use anyhow::Context;
use nalgebra::{DVector, Point3, Vector3};
use serde::{Deserialize, Serialize};
use shapeservo_edge_camera::node::{CameraPipeline, NodeConfig};
use shapeservo_edge_camera::{FrameSource, RgbdFrame, SimSource};
use shapeservo_gpu_predictor::PredictInput;
use shapeservo_planner::config::WorkspaceBounds;
use shapeservo_planner::{
    Clock, ControlCore, ExplorationConfig, FeatureSource, ManualClock, Observation, Phase, PlannerConfig, TickInput,
};
use shapeservo_protocol as protocol;
use shapeservo_shape::{BasisKind, FeatureSpec, FitMethod, NormBox, ShapeKind};
use shapeservo_sim::{OccluderState, Scenario as SimScenario};

use crate::fill::Filler;
use crate::metrics::{Box3, Metrics, TracePoint, compute};
use crate::scenario::{ExperimentScenario, Object, OccluderSchedule};

/// Control period, s (the paper's 10 Hz).
pub const PERIOD_S: f64 = 0.1;
/// Hidden share of a sheet or plate taken as seen and interpolated (3 of 32 points).
pub const SELF_OCCLUSION_FRACTION: f64 = 0.1;
/// The paper's saturation, m/s.
const SPEED_MPS: f64 = 0.01;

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

/// The camera edge's settings for `object` in `sim`: the sim's colours and Table 3's
/// features for its kind (rigid features for the plate).
pub fn camera_config(object: Object, sim: &SimScenario) -> anyhow::Result<NodeConfig> {
    let mut config = NodeConfig::for_sim(sim);
    if matches!(object, Object::Sheet | Object::Plate) {
        // The robot's wrist always covers a grid point or two of the sheet from this
        // camera; those are interpolated instead of leaving the sheet on a hold prior.
        config.fusion.interpolate_up_to_fraction = SELF_OCCLUSION_FRACTION;
    }
    config.features = Some(servo_spec(object, sim)?);
    config.validate()?;
    Ok(config)
}

/// The features the experiments servo on.
///
/// - Cable: Table 3's centerline features (LSM, Bernstein, n = 5).
/// - Loop: LSM with the periodic trigonometric basis, n = 3. Table 3's contour features
///   (MLS, the trigonometric basis of eq. (6) as written, PCA to one column) are of order
///   10³ on the sim's loop and moved by 18 % between two frames 1 mm apart, which no
///   Jacobian estimator can follow.
/// - Sheet: LSM with the polynomial basis, n_x = n_y = 2, normalised to the sheet's
///   camera-frame box at the start grown by half its size on every side. Table 3's surface
///   spec normalises with the unit box, which leaves the sheet's 15 cm in a sliver of it and
///   the normal matrix singular on some frames.
/// - Plate: Table 3's rigid features.
pub fn servo_spec(object: Object, sim: &SimScenario) -> anyhow::Result<FeatureSpec> {
    let n = sim.sample_points;
    let mut p = match object {
        Object::Cable => FeatureSpec::table3(ShapeKind::Centerline).params().clone(),
        Object::Loop => {
            let mut p = FeatureSpec::table3(ShapeKind::Contour).params().clone();
            p.method = FitMethod::Lsm;
            p.basis = BasisKind::TrigonometricPeriodic;
            p.order = 3;
            p.support_radius = None;
            p.pca_components = None;
            p
        }
        Object::Sheet => {
            let mut p = FeatureSpec::table3(ShapeKind::Surface).params().clone();
            p.method = FitMethod::Lsm;
            p.support_radius = None;
            p.pca_components = None;
            let points = shapeservo_sim::World::new(sim)?.object_points_camera(n)?;
            p.normalisation = Some(NormBox::around(&points, 0.5).context("the sheet spans no area in the camera's view")?);
            p
        }
        Object::Plate => FeatureSpec::table3(ShapeKind::Rigid).params().clone(),
    };
    p.num_points = n;
    Ok(FeatureSpec::new(p)?)
}

fn truth_points(source: &SimSource) -> Vec<[f64; 3]> {
    source.ground_truth().map(|g| g.points_camera.iter().map(|p| [p.x, p.y, p.z]).collect()).unwrap_or_default()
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

fn norm_diff(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| (x - y).powi(2)).sum::<f64>().sqrt()
}

/// The demonstration: on a private copy of the world, move the gripper by `offset` at the
/// saturation speed and take what the camera edge sees there, clear of any occluder.
struct Demonstration {
    start: Vec<f64>,
    target: Vec<f64>,
    r_start: [f64; 3],
    r_target: [f64; 3],
    start_points: Vec<[f64; 3]>,
    target_points: Vec<[f64; 3]>,
}

fn demonstrate(object: Object, sim: &SimScenario, offset: Vector3<f64>) -> anyhow::Result<Demonstration> {
    let mut source = SimSource::new(sim, PERIOD_S, None)?;
    source.set_occluder(Some(OccluderState::absent()));
    let mut camera = CameraPipeline::new(&camera_config(object, sim)?)?;
    let mut seq = 0;
    let mut observe = |source: &mut SimSource| -> anyhow::Result<protocol::Observation> {
        let frame = source.next_frame()?.context("the sim source ended")?;
        seq += 1;
        let obs = camera.process(seq, &frame)?;
        anyhow::ensure!(obs.usable, "the camera cannot see the {} at the demonstrated pose", object.name());
        Ok(obs)
    };
    let start = observe(&mut source)?;
    let r_start = source.world().gripper_position();
    let start_points = truth_points(&source);
    let steps = (offset.amax() / (SPEED_MPS * PERIOD_S)).ceil().max(1.0) as usize;
    source.set_velocity(offset / (steps as f64 * PERIOD_S));
    for _ in 0..steps {
        observe(&mut source)?;
    }
    source.set_velocity(Vector3::zeros());
    let target = observe(&mut source)?;
    let r_target = source.world().gripper_position();
    anyhow::ensure!(
        (r_target - r_start - offset).amax() < 1e-3,
        "the gripper could not reach the demonstrated offset (a workspace wall?): it moved {:?}",
        (r_target - r_start).as_slice()
    );
    Ok(Demonstration {
        start: start.features,
        target: target.features,
        r_start: [r_start.x, r_start.y, r_start.z],
        r_target: [r_target.x, r_target.y, r_target.z],
        start_points,
        target_points: truth_points(&source),
    })
}

/// The occluder at servo tick `tick`, or none outside the schedule.
fn occluder_at(schedule: &OccluderSchedule, tick: u64, phase: f64, source: &SimSource) -> anyhow::Result<OccluderState> {
    if tick < schedule.start_tick || tick >= schedule.end_tick {
        return Ok(OccluderState::absent());
    }
    let world = source.world();
    let points = world.object_points(64)?;
    let t = (tick - schedule.start_tick) as f64;
    let [a, b] = schedule.sweep;
    let along = a + (b - a) * 0.5 * (1.0 - (2.0 * std::f64::consts::PI * t / schedule.period_ticks + phase).cos());
    let at = points[((points.len() - 1) as f64 * along).round() as usize];
    let eye = source.camera().extrinsics().optical_center_world();
    let center = at + (eye - at) * schedule.towards_camera;
    Ok(world.occluder_facing_camera(Point3::from(center.coords), schedule.size_m, schedule.size_m))
}

/// SplitMix64: a small deterministic generator for the experiments' own randomness.
#[derive(Debug, Clone)]
pub struct SplitMix(pub u64);

impl SplitMix {
    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut x = self.0;
        x = (x ^ (x >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        x = (x ^ (x >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        x ^ (x >> 31)
    }

    /// Uniform in [0, 1).
    pub fn uniform(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64
    }

    /// Standard normal (Box–Muller).
    pub fn normal(&mut self) -> f64 {
        let a = self.uniform().max(f64::MIN_POSITIVE);
        let b = self.uniform();
        (-2.0 * a.ln()).sqrt() * (2.0 * std::f64::consts::PI * b).cos()
    }
}

/// A seed-dependent phase in [0, 2π), so that seeds move the occluder differently.
fn phase_of(seed: u64) -> f64 {
    SplitMix(seed).uniform() * 2.0 * std::f64::consts::PI
}

fn planner_config(scenario: &ExperimentScenario, workspace: &WorkspaceBounds, threshold: f64) -> PlannerConfig {
    let method = scenario.method;
    let mut config = PlannerConfig {
        estimator: method.estimator(),
        mpc: method.mpc(workspace),
        exploration: Some(ExplorationConfig::default()),
        ..PlannerConfig::default()
    };
    config.control.done_threshold = threshold;
    config.control.period_s = PERIOD_S;
    config
}

/// Runs `scenario` with `filler`, writing its per-tick planner log to `log` when given.
pub fn run(scenario: &ExperimentScenario, filler: &Filler, log: Option<&Path>) -> anyhow::Result<RunResult> {
    scenario.validate()?;
    let sim = scenario.sim_scenario()?;
    let offset = Vector3::from(scenario.target_offset());
    let demo = demonstrate(scenario.object, &sim, offset)?;
    let initial_error = norm_diff(&demo.target, &demo.start);
    anyhow::ensure!(initial_error > 0.0, "the demonstrated target equals the start");
    let threshold = scenario.threshold_fraction * initial_error;

    let m = scenario.workspace_margin_m;
    let workspace = Box3 {
        min_m: std::array::from_fn(|i| demo.r_start[i].min(demo.r_target[i]) - m),
        max_m: std::array::from_fn(|i| demo.r_start[i].max(demo.r_target[i]) + m),
    };
    // The margin keeps the exploration's ±step around the start inside the box
    // (`ExperimentScenario::validate` asks for more than the step).
    let bounds = WorkspaceBounds { min_m: workspace.min_m, max_m: workspace.max_m };
    let config = planner_config(scenario, &bounds, threshold);
    let clock = ManualClock::new();
    let target = DVector::from_vec(demo.target.clone());
    let mut core = ControlCore::new(config, target.len(), clock.clone(), None)?;

    let camera_config = camera_config(scenario.object, &sim)?;
    let mut source = SimSource::new(&sim, PERIOD_S, None)?;
    source.set_occluder(Some(OccluderState::absent()));
    let mut camera = CameraPipeline::new(&camera_config)?;
    // A second camera edge that always sees the clear view: the true feature error.
    let mut clear_camera = CameraPipeline::new(&camera_config)?;
    let phase = phase_of(scenario.seed);

    let mut writer = match log {
        Some(path) => Some(std::io::BufWriter::new(
            std::fs::File::create(path).with_context(|| format!("cannot create {}", path.display()))?,
        )),
        None => None,
    };
    let mut trace = Vec::new();
    let mut exploration_ticks = 0u64;
    let mut servo_tick = 0u64;
    let mut converged = false;
    let mut occluded = false;
    let mut observation_errors = Vec::new();
    let mut camera_errors = 0u64;
    let mut last_true_error = initial_error;
    let mut snapshot: Option<OcclusionSnapshot> = None;
    let max_total = scenario.max_ticks + 1_000;
    let mut aborted = None;
    for seq in 1..=max_total {
        // The world may refuse where a controller drove it (a quasi-static solve that does
        // not converge): the run ends there as not converged, and says why.
        let frame: RgbdFrame = match source.next_frame() {
            Ok(Some(frame)) => frame,
            Ok(None) => anyhow::bail!("the sim source ended"),
            Err(e) => {
                aborted = Some(format!("servo tick {servo_tick}: {e}"));
                break;
            }
        };
        // A frame the camera edge cannot process is a lost frame, as on the real node.
        let obs = match camera.process(seq, &frame) {
            Ok(obs) => Some(obs),
            Err(e) => {
                tracing::debug!(seq, error = %e, "frame lost");
                camera_errors += 1;
                None
            }
        };
        let obs_usable = obs.as_ref().is_some_and(|o| o.usable);
        let truth = truth_points(&source);
        let clear = if occluded {
            clear_camera.process(seq, &source.render_with(&OccluderState::absent())?.0)
        } else {
            clear_camera.process(seq, &frame)
        };
        if let Ok(clear) = clear
            && clear.usable
        {
            last_true_error = norm_diff(&target.as_slice()[..], &clear.features);
            // Curves only: a surface's truth is a sparse grid, not a surface to measure to.
            let curve = matches!(scenario.object, Object::Cable | Object::Loop);
            if !occluded
                && curve
                && let Some(e) = distance_to_curve(&clear.points, &truth, scenario.object == Object::Loop)
            {
                observation_errors.push(e);
            }
        }
        let observation = obs.as_ref().filter(|o| o.usable).map(|obs| Observation {
            features: DVector::from_vec(obs.features.clone()),
            captured_at: clock.now(),
            source: match obs.filled_from {
                protocol::FilledFrom::None => FeatureSource::FullyVisible,
                protocol::FilledFrom::Prediction { .. } => FeatureSource::FilledFromFreshPrediction,
                protocol::FilledFrom::Hold => FeatureSource::FilledFromStaleHold,
            },
        });
        let r = source.world().gripper_position().coords;
        let out = core.tick(&TickInput {
            observation: observation.as_ref(),
            robot_position: r,
            target: &target,
            predictor_alive: !matches!(filler, Filler::Hold),
        });
        if let Some(obs) = obs.as_ref()
            && obs.usable
            && matches!(obs.filled_from, protocol::FilledFrom::Prediction { .. })
            && snapshot.as_ref().is_none_or(|s| obs.visible_fraction() < visible_share(&s.visible))
        {
            snapshot = Some(OcclusionSnapshot {
                servo_tick,
                truth: truth.clone(),
                fused: obs.points.clone(),
                visible: obs.visible.clone(),
            });
        }
        if let Some(w) = writer.as_mut() {
            serde_json::to_writer(&mut *w, &out.log).context("writing the run log")?;
            w.write_all(b"\n")?;
        }
        let u = out.command.velocity_mps;
        match core.phase() {
            Phase::WaitingForFeatures | Phase::Exploring => exploration_ticks += 1,
            Phase::Failed => anyhow::bail!("the exploration failed after {exploration_ticks} ticks"),
            Phase::Servoing | Phase::BlindStop | Phase::Done => {
                trace.push(TracePoint {
                    tick: servo_tick,
                    error: out.status.error_norm,
                    true_error: last_true_error,
                    r: [r.x, r.y, r.z],
                    u: [u.x, u.y, u.z],
                    q3: out.status.q3,
                    t1: out.log.t1,
                    t2: out.log.t2,
                    occluded,
                    visible_fraction: obs.as_ref().map_or(0.0, |o| o.visible_fraction()),
                    fallback: out.status.fallback,
                });
                servo_tick += 1;
            }
        }
        if core.phase() == Phase::Done {
            converged = true;
            break;
        }
        if servo_tick >= scenario.max_ticks {
            break;
        }
        anyhow::ensure!(
            exploration_ticks < 1_000,
            "still exploring after {exploration_ticks} ticks"
        );
        // The prediction for the next frame, from this frame's shape and command.
        if let Some(obs) = obs.as_ref().filter(|_| obs_usable)
            && let Some(points) = filler.predict(&PredictInput { c_k: obs.points.clone(), r_k: [r.x, r.y, r.z], u_k: [u.x, u.y, u.z] })?
        {
            camera.offer_prediction(
                &protocol::Prediction {
                    header: protocol::Header::new(protocol::MessageKind::Prediction, seq, obs.header.sender.clone()),
                    for_seq: seq + 1,
                    from_seq: seq,
                    model: protocol::ModelId::new(filler.model_id().to_owned())?,
                    points,
                    latency_us: 0,
                },
                frame.timestamp_ns,
            )?;
        }
        let occluder = match &scenario.occluder {
            Some(schedule) if servo_tick > 0 || core.phase() == Phase::Servoing => {
                occluder_at(schedule, servo_tick, phase, &source)?
            }
            _ => OccluderState::absent(),
        };
        occluded = occluder.present;
        source.set_occluder(Some(occluder));
        source.set_velocity(u);
        clock.advance(Duration::from_secs_f64(PERIOD_S));
    }
    if let Some(w) = writer.as_mut() {
        w.flush()?;
    }
    // The final error on a clear view, not on a filled shape.
    let (clear_frame, truth) = source.render_with(&OccluderState::absent())?;
    let final_error = match clear_camera.process(max_total + 1, &clear_frame) {
        Ok(o) if o.usable => norm_diff(target.as_slice(), &o.features),
        _ => last_true_error,
    };
    let metrics = compute(&trace, threshold, converged, final_error, &workspace);
    Ok(RunResult {
        scenario: scenario.clone(),
        metrics,
        exploration_ticks,
        workspace,
        r_start_m: demo.r_start,
        r_target_m: demo.r_target,
        observation_error_m: (!observation_errors.is_empty())
            .then(|| observation_errors.iter().sum::<f64>() / observation_errors.len() as f64),
        fill_model: filler.model_id().to_owned(),
        camera_errors,
        aborted,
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
