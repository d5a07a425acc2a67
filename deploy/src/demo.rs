//! `shapeservo demo`, in-process: the simulated cable, its virtual D455, the camera edge's
//! extraction and occlusion-aware fusion, the shape features and the planner's control
//! core, closed in one loop with a scripted occlusion. No Zenoh and no SPN: hidden points
//! are filled from the last fused shape (hold), and the planner dead-reckons on Ĵ while
//! the fill is stale.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Duration;

use anyhow::Context;
use nalgebra::{DVector, Point3, Vector3};
use shapeservo_edge_camera::{
    Extraction, ExtractionConfig, Extractor, FilledFrom, FrameSource, Fusion, FusionConfig,
    FusionOutcome, NearestPointRegistrar, SimSource,
};
use shapeservo_planner::config::WorkspaceBounds;
use shapeservo_planner::{
    Clock, ControlCore, ExplorationConfig, FeatureSource, ManualClock, Observation, Phase,
    PlannerConfig, TickInput,
};
use shapeservo_shape::{FeatureExtractor, FeatureSpec, ShapeKind};
use shapeservo_sim::{ObjectKind, OccluderState, Scenario};

/// Control period, s (the paper's 10 Hz).
pub const PERIOD_S: f64 = 0.1;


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
}

impl Default for DemoConfig {
    fn default() -> Self {
        Self {
            out_dir: PathBuf::from("runs/demo"),
            max_ticks: 400,
            occlusion_servo_ticks: 10..25,
            target_offset_m: Vector3::new(-0.04, 0.03, -0.03),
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
    pub workspace_violations: u64,
    pub run_log: PathBuf,
}

struct Pipeline {
    source: SimSource,
    extractor: Extractor,
    fusion: Fusion<NearestPointRegistrar>,
    features: FeatureExtractor,
}

/// One frame through the camera edge: extract, fuse, fit.
struct Frame {
    features: Option<DVector<f64>>,
    filled_from: FilledFrom,
    visible_fraction: f64,
}

impl Pipeline {
    fn new(scenario: &Scenario) -> anyhow::Result<Self> {
        let mut source = SimSource::new(scenario, PERIOD_S, None)?;
        source.set_occluder(Some(OccluderState::absent()));
        let extractor = Extractor::new(ExtractionConfig::for_sim(scenario))?;
        let fusion = Fusion::new(
            FusionConfig { num_points: scenario.sample_points, ..FusionConfig::default() },
            NearestPointRegistrar { match_radius_m: 0.015, ..NearestPointRegistrar::default() },
        )?;
        let spec = FeatureSpec::table3(ShapeKind::Centerline);
        anyhow::ensure!(
            spec.num_points() == scenario.sample_points,
            "the feature spec wants {} points, the scenario gives {}",
            spec.num_points(),
            scenario.sample_points
        );
        Ok(Self { source, extractor, fusion, features: FeatureExtractor::new(&spec)? })
    }

    fn step(&mut self, velocity_mps: Vector3<f64>) -> anyhow::Result<Frame> {
        self.source.set_velocity(velocity_mps);
        let frame = self.source.next_frame()?.context("the sim source ended")?;
        let extraction = self.extractor.extract(&frame)?;
        let visible_fraction = match &extraction {
            Extraction::Usable(shape) => shape.visible_fraction(),
            Extraction::Unusable(_) => 0.0,
        };
        match self.fusion.fuse(frame.seq, frame.timestamp_ns, &extraction)? {
            FusionOutcome::Fused(fused) => {
                let s = self.features.features(&fused.points)?;
                Ok(Frame { features: Some(DVector::from_vec(s)), filled_from: fused.filled_from, visible_fraction })
            }
            FusionOutcome::Unusable(_) => Ok(Frame { features: None, filled_from: FilledFrom::Hold, visible_fraction }),
        }
    }

    /// An occluder that hides about a third of the cable from the camera.
    fn occluder(&self) -> anyhow::Result<OccluderState> {
        let eye = self.source.camera().extrinsics().optical_center_world();
        let points = self.source.world().object_points(64)?;
        let at = points[points.len() * 55 / 100];
        let center = at + (eye - at) * 0.4;
        Ok(OccluderState::facing(Point3::from(center.coords), &eye, 0.075, 0.075))
    }

    /// Moves the gripper by `offset` at the paper's saturation speed.
    fn move_by(&mut self, offset: Vector3<f64>) -> anyhow::Result<Frame> {
        let steps = (offset.amax() / (0.01 * PERIOD_S)).ceil().max(1.0) as usize;
        for _ in 0..steps {
            self.step(offset / (steps as f64 * PERIOD_S))?;
        }
        // One frame at zero velocity, taken where the motion ended.
        self.step(Vector3::zeros())
    }
}

fn filled_name(f: &FilledFrom) -> &'static str {
    match f {
        FilledFrom::None => "none",
        FilledFrom::Prediction { .. } => "prediction",
        FilledFrom::Hold => "hold",
    }
}

/// Runs the demo, calling `progress` once per tick.
pub fn run(config: &DemoConfig, mut progress: impl FnMut(&TickLine)) -> anyhow::Result<DemoSummary> {
    std::fs::create_dir_all(&config.out_dir)
        .with_context(|| format!("cannot create {}", config.out_dir.display()))?;
    let run_log = config.out_dir.join("run.jsonl");
    let mut log = std::io::BufWriter::new(
        std::fs::File::create(&run_log).with_context(|| format!("cannot create {}", run_log.display()))?,
    );

    let scenario = Scenario::default_for(ObjectKind::Cable);
    let mut pipe = Pipeline::new(&scenario)?;

    // Demonstrate a reachable target: move there, take the features, come back.
    let start = pipe.step(Vector3::zeros())?.features.context("the cable is not visible at the start")?;
    let target = pipe.move_by(config.target_offset_m)?.features.context("the cable is not visible at the target")?;
    let mut frame = pipe.move_by(-config.target_offset_m)?;
    let initial_error = (&target - &start).norm();

    let mut planner = PlannerConfig { exploration: Some(ExplorationConfig::default()), ..PlannerConfig::default() };
    planner.control.done_threshold = 0.05 * initial_error;
    let g = scenario.gripper.clone();
    // Keep 5 mm inside the sim's own workspace walls.
    planner.mpc.workspace = Some(WorkspaceBounds {
        min_m: [g.workspace_min_m[0] + 0.005, g.workspace_min_m[1] + 0.005, g.workspace_min_m[2] + 0.005],
        max_m: [g.workspace_max_m[0] - 0.005, g.workspace_max_m[1] - 0.005, g.workspace_max_m[2] - 0.005],
    });
    let threshold = planner.control.done_threshold;
    let clock = ManualClock::new();
    let p = target.len();
    let mut core = ControlCore::new(planner, p, clock.clone(), None)?;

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
        workspace_violations: 0,
        run_log: run_log.clone(),
    };
    let mut servo_ticks = 0u64;
    let mut occluded = false;
    for k in 0..config.max_ticks {
        let observation = frame.features.as_ref().map(|features| Observation {
            features: features.clone(),
            captured_at: clock.now(),
            source: match frame.filled_from {
                FilledFrom::None => FeatureSource::FullyVisible,
                FilledFrom::Prediction { .. } => FeatureSource::FilledFromFreshPrediction,
                FilledFrom::Hold => FeatureSource::FilledFromStaleHold,
            },
        });
        let r = pipe.source.world().gripper_position().coords;
        let out = core.tick(&TickInput {
            observation: observation.as_ref(),
            robot_position: r,
            target: &target,
            predictor_alive: false,
        });
        serde_json::to_writer(&mut log, &out.log).context("writing the run log")?;
        log.write_all(b"\n")?;
        summary.ticks = k + 1;
        if frame.features.is_none() {
            summary.unusable_frames += 1;
        }
        if matches!(frame.filled_from, FilledFrom::Hold) {
            summary.hold_ticks += 1;
        }
        if out.status.fallback {
            summary.fallback_ticks += 1;
        }
        if occluded {
            summary.occluded_ticks += 1;
        }
        progress(&TickLine {
            tick: k,
            phase: out.status.phase,
            error: out.status.error_norm,
            filled_from: filled_name(&frame.filled_from),
            visible_fraction: frame.visible_fraction,
            fallback: out.status.fallback,
        });
        if out.status.phase == Phase::Done {
            summary.converged = true;
            break;
        }
        if out.status.phase == Phase::Servoing {
            servo_ticks += 1;
        }
        let want_occluder = config.occlusion_servo_ticks.contains(&servo_ticks);
        if want_occluder != occluded {
            occluded = want_occluder;
            let state = if occluded { pipe.occluder()? } else { OccluderState::absent() };
            pipe.source.set_occluder(Some(state));
        }
        frame = pipe.step(out.command.velocity_mps)?;
        // The sim stops the gripper at its workspace walls; touching one is a violation.
        let r = pipe.source.world().gripper_position();
        if (0..3).any(|i| r[i] <= g.workspace_min_m[i] + 1e-9 || r[i] >= g.workspace_max_m[i] - 1e-9) {
            summary.workspace_violations += 1;
        }
        clock.advance(Duration::from_secs_f64(PERIOD_S));
    }
    log.flush()?;
    // The final error is measured on a clear view, not on a filled shape.
    pipe.source.set_occluder(Some(OccluderState::absent()));
    if let Some(s) = pipe.step(Vector3::zeros())?.features {
        summary.final_error = (&target - s).norm();
    }
    write_summary(&config.out_dir, &summary)?;
    Ok(summary)
}

fn write_summary(dir: &Path, summary: &DemoSummary) -> anyhow::Result<()> {
    let path = dir.join("summary.json");
    std::fs::write(&path, serde_json::to_string_pretty(summary)?)
        .with_context(|| format!("cannot write {}", path.display()))
}
