//! What predicts the hidden part of the object during an experiment: the SPN, the
//! linear J_c baseline, or nothing (hold). Both predictors learn from the same motor
//! babbling in the experiment's own sim world, and trained SPNs are cached so that the
//! four methods of one object share one model.

use std::path::{Path, PathBuf};

use anyhow::Context;
use shapeservo_gpu_predictor::{
    Arch, LinearJacobian, ModelPackage, PredictInput, Predictor, Sample, SpnConfig, TrainOptions,
};
use shapeservo_sim::Scenario as SimScenario;

use crate::scenario::{ExperimentScenario, Fill};

/// Babbling transitions the predictors learn from. With 3 000 instead of 1 200 (2 epochs,
/// the rollout loss), the SPN's rollouts on the held-out babbling at h = 1, 5 and 10 went
/// from 0.75, 0.75 and 0.81× the linear model's (fitted on the same transitions) to 0.73,
/// 0.70 and 0.72× on the cable, from 0.76, 0.78 and 0.83× to 0.75, 0.75 and 0.81× on the
/// loop and from 0.93, 0.88 and 0.90× to 0.91, 0.73 and 0.72× on the sheet
/// (`shapeservo-experiment rollouts`). Training then took 324, 277 and 177 s on this
/// 2-core machine, against the 10 minutes an object may take.
pub const TRAINING_SAMPLES: usize = 3000;
/// Steps of the SPN's training loss (gpu-predictor's `TrainOptions::rollout_steps`). Ten
/// measured best through the camera edge at the 90 s budget: on the cable's held-out
/// babbling, rollouts of 1, 5, 10 and 20 steps came to 0.570, 0.556, 0.640 and 0.677 mm
/// against 0.575, 0.655, 0.918 and 1.432 with one step (experiments/README.md).
pub const ROLLOUT_STEPS: usize = 10;
/// The network the experiments train by default: the paper's network as a correction of
/// the affine model (gpu-predictor's `--arch affine`). Through the camera edge, on
/// babbling over the task box ([`babbling_box`]), it filled the default CM3 best on every
/// object, seeds 1–5: 0.67, 0.56 and 3.23 mm on the cable, the loop and the sheet against
/// 0.86, 0.80 and 4.61 mm with `linear` and 0.86, 0.93 and 3.88 mm with the linear J_c, on
/// 30b0e9f, whose walk could leave the box; 0.60, 0.52 and 2.80 mm against the linear J_c's
/// 0.83, 0.88 and 3.40 in the report (experiments/README.md, "Fill"). `shapeservo train` keeps gpu-predictor's
/// [`shapeservo_gpu_predictor::DEFAULT_ARCH`], measured on the sim's own points.
pub const DEFAULT_ARCH: Arch = Arch::Affine;
/// Epochs of that training; the best is kept. With the learning rate lowered along a half
/// cosine over them and the batch-norm statistics re-estimated before each validation
/// ([`training_options`]), 3 epochs took 282, 308 and 132 s on this 2-core machine for the
/// cable, the loop and the sheet (one epoch of the 10-step loss on the 2 400 training
/// transitions: 69–97, 85–104 and 39–41 s), against the 10 minutes an object may take. A
/// count rather than a time, so that a loaded machine trains the same model.
pub const TRAINING_EPOCHS: usize = 3;
/// The seed of that babbling.
const BABBLING_SEED: u64 = 7;

/// A one-step shape predictor: ĉ_{k+1} from c̄_k, r_k and u_k.
#[derive(Debug)]
pub enum Filler {
    Spn(Box<Predictor>),
    Linear(LinearJacobian),
    Hold,
    Truth,
}

impl Filler {
    /// The model id carried in `filled_from`.
    pub fn model_id(&self) -> &str {
        match self {
            Filler::Spn(p) => p.id(),
            Filler::Linear(_) => "linear-jc",
            Filler::Hold => "hold",
            Filler::Truth => "truth",
        }
    }

    /// The prediction for the next frame, or none when this filler does not predict (hold,
    /// and the truth, which the cell gives its next clear view through `Fill`).
    pub fn predict(&self, input: &PredictInput) -> anyhow::Result<Option<Vec<[f64; 3]>>> {
        match self {
            Filler::Spn(p) => Ok(Some(p.predict(input)?)),
            Filler::Linear(l) => Ok(Some(l.predict(input))),
            Filler::Hold | Filler::Truth => Ok(None),
        }
    }
}

/// The cell's fill: the predictor runs in-process where the nodes run it in the predictor
/// service.
impl shapeservo_cell::Fill for &Filler {
    fn model_id(&self) -> &str {
        Filler::model_id(self)
    }

    fn alive(&self) -> bool {
        !matches!(self, Filler::Hold)
    }

    fn needs_next_clear_view(&self) -> bool {
        matches!(self, Filler::Truth)
    }

    fn predict(&mut self, input: &shapeservo_cell::FillInput) -> anyhow::Result<Option<Vec<[f64; 3]>>> {
        match self {
            Filler::Truth => shapeservo_cell::Truth.predict(input),
            _ => Filler::predict(self, &PredictInput { c_k: input.c_k.clone(), r_k: input.r_k, u_k: input.u_k }),
        }
    }
}

/// How SPNs are trained when a scenario names none.
#[derive(Debug, Clone)]
pub struct TrainingPlan {
    /// Where trained packages are kept and looked up.
    pub cache_dir: PathBuf,
    /// Epochs of one training (the best epoch is kept).
    pub epochs: usize,
    /// A wall-time bound on it too, s; none: the epochs alone decide.
    pub seconds: Option<f64>,
    /// Steps of the training loss.
    pub rollout_steps: usize,
    /// The network trained.
    pub arch: Arch,
    pub progress: bool,
}

/// Motor babbling seen through the camera edge: the transitions (c̄_k, r_k, u_k, c̄_{k+1})
/// between consecutive clear frames, with c̄ as the camera edge orders and resamples it,
/// which is what the predictor is fed during a run (the sim's own point order differs,
/// for the loop by where the contour starts). The gripper covers the task's workspace
/// ([`babbling_box`]) with smoothly varying velocities within the saturation, each stretch
/// heading for a point drawn in the box.
pub fn camera_babbling(scenario: &ExperimentScenario, sim: &SimScenario, samples: usize, seed: u64) -> anyhow::Result<Vec<Sample>> {
    camera_babbling_observed(scenario, sim, samples, seed, &mut |_, _, _| Ok(()))
}

/// [`camera_babbling`], and the camera's noise floor on it: every state it keeps is also
/// rendered under an independent draw of the depth noise and extracted again, and the
/// floor is the mean per-point distance between the two extractions ÷ √2. That is what a
/// predictor of the true shape scores, per point, against one noisy extraction: no
/// rollout error measured against the camera's points can be below it. Returns the
/// transitions, the floor (m) and the states it is over.
pub fn camera_babbling_and_floor(scenario: &ExperimentScenario, sim: &SimScenario, samples: usize, seed: u64) -> anyhow::Result<(Vec<Sample>, f64, usize)> {
    let mut twin = Twin::new(scenario, sim)?;
    let mut distances = Vec::new();
    let out = camera_babbling_observed(scenario, sim, samples, seed, &mut |world, seq, o| {
        if let Some(again) = twin.extract(world, seq)? {
            distances.push(shapeservo_gpu_predictor::dataset::mean_point_error(&o.points, &again.points));
        }
        Ok(())
    })?;
    anyhow::ensure!(!distances.is_empty(), "no state was seen in full twice");
    Ok((out, distances.iter().sum::<f64>() / distances.len() as f64 / std::f64::consts::SQRT_2, distances.len()))
}

/// The experiments' camera with another depth-noise seed, and its own camera edge: a second,
/// independent extraction of a state.
pub struct Twin {
    camera: shapeservo_sim::Camera,
    pipeline: shapeservo_edge_camera::node::CameraPipeline,
}

impl std::fmt::Debug for Twin {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Twin").finish_non_exhaustive()
    }
}

impl Twin {
    pub fn new(scenario: &ExperimentScenario, sim: &SimScenario) -> anyhow::Result<Self> {
        let other = SimScenario { seed: sim.seed ^ 0x9E37_79B9_7F4A_7C15, ..sim.clone() };
        let config = crate::setup::camera_config(scenario.object, sim)?;
        Ok(Self { camera: shapeservo_sim::Camera::new(&other)?, pipeline: shapeservo_edge_camera::node::CameraPipeline::new(&config)? })
    }

    /// `world` with no occluder, rendered and extracted as frame `seq`; None unless it is
    /// seen in full.
    pub fn extract(&mut self, world: &shapeservo_sim::World, seq: u64) -> anyhow::Result<Option<shapeservo_protocol::Observation>> {
        let (frame, _) = shapeservo_edge_camera::node::render_world(&self.camera, world, &shapeservo_sim::OccluderState::absent(), seq)?;
        Ok(self.pipeline.process(seq, &frame).ok().filter(seen_in_full))
    }
}

fn seen_in_full(o: &shapeservo_protocol::Observation) -> bool {
    o.usable && o.filled_from == shapeservo_protocol::FilledFrom::None
}

/// [`camera_babbling`]'s walk, calling `observe` with the world, the frame's sequence number
/// and the observation of every frame seen in full.
pub fn camera_babbling_observed(
    scenario: &ExperimentScenario,
    sim: &SimScenario,
    samples: usize,
    seed: u64,
    observe: &mut dyn FnMut(&shapeservo_sim::World, u64, &shapeservo_protocol::Observation) -> anyhow::Result<()>,
) -> anyhow::Result<Vec<Sample>> {
    use shapeservo_edge_camera::FrameSource;
    let mut source = shapeservo_edge_camera::SimSource::new(sim, crate::setup::PERIOD_S, None)?;
    source.set_occluder(Some(shapeservo_sim::OccluderState::absent()));
    let config = crate::setup::camera_config(scenario.object, sim)?;
    let mut camera = shapeservo_edge_camera::node::CameraPipeline::new(&config)?;
    let (low, high) = babbling_box(scenario, source.world().gripper_position().coords);
    let mut rng = shapeservo_sim::SplitMix::new(seed);
    let mut u = nalgebra::Vector3::<f64>::zeros();
    let mut goal = source.world().gripper_position().coords;
    let mut out = Vec::with_capacity(samples);
    // The last observation seen in full: its points, the gripper position and the velocity sent.
    let mut previous: Option<PredictInput> = None;
    let mut seq = 0;
    while out.len() < samples {
        seq += 1;
        anyhow::ensure!(seq < 4 * samples as u64 + 100, "too few clear frames while babbling ({} of {samples})", out.len());
        let frame = source.next_frame()?.context("the sim source ended")?;
        let r = source.world().gripper_position();
        let obs = camera.process(seq, &frame).ok().filter(seen_in_full);
        if let Some(o) = obs.as_ref() {
            observe(source.world(), seq, o)?;
        }
        if let (Some(input), Some(o)) = (previous.take(), obs.as_ref()) {
            out.push(Sample { input, c_next: o.points.clone() });
        }
        if seq % GOAL_TICKS == 1 {
            goal = nalgebra::Vector3::from_fn(|axis, _| low[axis] + rng.uniform() * (high[axis] - low[axis]));
        }
        for axis in 0..3 {
            // Full speed towards the goal from 5 mm away; the noise takes over near it. The
            // step stays inside the box, as the controllers' workspace rows keep theirs.
            let pull = (goal[axis] - r[axis]) / 0.01;
            let v = (0.85 * u[axis] + 0.004 * rng.normal() + 0.003 * pull).clamp(-BABBLING_SPEED_MPS, BABBLING_SPEED_MPS);
            let (lo, hi) = ((low[axis] - r[axis]) / crate::setup::PERIOD_S, (high[axis] - r[axis]) / crate::setup::PERIOD_S);
            u[axis] = if lo <= hi { v.clamp(lo, hi) } else { v };
        }
        if let Some(o) = obs {
            previous = Some(PredictInput { c_k: o.points, r_k: [r.x, r.y, r.z], u_k: [u.x, u.y, u.z] });
        }
        source.set_velocity(u);
    }
    Ok(out)
}

/// Ticks of one stretch of the babbling towards its goal: 4 s, 4 cm at full speed.
const GOAL_TICKS: u64 = 40;

/// The babbling's speed bound per axis: the controllers' saturation (§VII).
const BABBLING_SPEED_MPS: f64 = 0.01;

/// Where the babbling takes the gripper: the box spanned by its start `start` and the
/// demonstrated target, grown by the scenario's workspace margin, which is the task box the
/// CM3 and CM4 controllers are bounded to and the region every method's run crosses. A
/// predictor learns the object's motion where it will fill it. Around the start alone
/// (within ±4 cm, pulled back to it) the sheet's babbling had reached 1.4 of the 3 cm to its
/// default target on x, 1.3 of 2 on y and 1.7 of 3 on z, and the servo runs beyond it; over
/// the task box (30b0e9f, whose walk could still leave it), the default CM3's fill error (seeds
/// 1–5) went from 1.28 to 0.86 mm on the cable and from 1.06 to 0.80 mm on the loop with
/// the `linear` SPN, and from 5.49 to 3.88 mm on the sheet with the linear model
/// (experiments/README.md, "Fill").
pub fn babbling_box(scenario: &ExperimentScenario, start: nalgebra::Vector3<f64>) -> (nalgebra::Vector3<f64>, nalgebra::Vector3<f64>) {
    let target = start + nalgebra::Vector3::from(scenario.target_offset());
    let m = nalgebra::Vector3::repeat(scenario.workspace_margin_m);
    (start.inf(&target) - m, start.sup(&target) + m)
}

/// The depth noise of the training data's babbling, whatever the run's seed: the paper
/// scenarios' seed, with which `--all` prepares one filler per object for all its seeds.
/// A model, like its cache name, then does not depend on the seed of the run that made it,
/// and a case run on its own fills with the model its `--all` run used. Drawn with the
/// run's seed, the linear model of a plate run on its own (seed 3) differed from the
/// report's, their features parted at the first filled tick, and the one converged in 82
/// ticks where the other ran out of its 400.
pub const TRAINING_NOISE_SEED: u64 = 1;

/// The training data: [`camera_babbling`] with the depth noise of [`TRAINING_NOISE_SEED`].
fn babbling(scenario: &ExperimentScenario, sim: &SimScenario) -> anyhow::Result<Vec<Sample>> {
    let sim = SimScenario { seed: TRAINING_NOISE_SEED, ..sim.clone() };
    camera_babbling(scenario, &sim, TRAINING_SAMPLES, BABBLING_SEED).context("babbling in the sim for training data")
}

/// The cached SPN's file name: the object, the scales, the architecture, and a content
/// hash of everything that decides the model: the sim world and the camera edge's
/// configuration it was trained through, and the extraction's revision (so that a change
/// to any of them, such as how the camera samples a sheet, trains a new model), the
/// architecture, the number of transitions, the seeds and the training settings.
fn cache_name(s: &ExperimentScenario, sim: &SimScenario, plan: &TrainingPlan) -> anyhow::Result<String> {
    let camera = crate::setup::camera_config(s.object, sim)?;
    let mut sim = sim.clone();
    // The run's name and seed do not change what the model learns from.
    sim.name.clear();
    sim.seed = 0;
    let o = training_options(plan);
    // The babbling's box, as offsets from the start (the target and the margin), and the
    // extraction's revision.
    let recipe = (
        (s.target_offset(), s.workspace_margin_m, shapeservo_edge_camera::EXTRACTION_REVISION),
        plan.arch.name(),
        TRAINING_SAMPLES,
        BABBLING_SEED,
        (o.seed, o.batch_size, o.learning_rate, o.max_epochs, o.patience, o.plateau_epochs, o.max_seconds, o.zeta_mre, o.cosine_decay, o.recalibrate_batch_norm),
    );
    // A rollout loss joins the key; one step is left out, so that the caches of one-step
    // models keep their names.
    let key = if o.rollout_steps > 1 {
        serde_json::to_vec(&(&sim, &camera, recipe, o.rollout_steps))?
    } else {
        serde_json::to_vec(&(&sim, &camera, recipe))?
    };
    let hash = shapeservo_shape::fnv1a(&key);
    Ok(format!("{}-k{}-l{}-{}-{hash:016x}.spn", s.object.name(), s.stiffness_scale, s.size_scale, plan.arch.name()))
}

/// The filler `scenario` asks for, training (or loading a cached) SPN when needed.
pub fn prepare(scenario: &ExperimentScenario, sim: &SimScenario, plan: &TrainingPlan) -> anyhow::Result<Filler> {
    match scenario.fill {
        Fill::Hold => Ok(Filler::Hold),
        Fill::Truth => Ok(Filler::Truth),
        Fill::Linear => Ok(Filler::Linear(LinearJacobian::fit(&babbling(scenario, sim)?)?)),
        Fill::Spn => {
            let path = match &scenario.model {
                Some(path) => path.clone(),
                None => {
                    let path = plan.cache_dir.join(cache_name(scenario, sim, plan)?);
                    if !path.exists() {
                        train_into(&path, scenario, sim, plan)?;
                    }
                    path
                }
            };
            let predictor = Predictor::load(&path).with_context(|| format!("cannot load the SPN {}", path.display()))?;
            anyhow::ensure!(
                predictor.metadata().config.n_points == sim.sample_points,
                "the SPN {} predicts {} points, the experiment has {}",
                path.display(),
                predictor.metadata().config.n_points,
                sim.sample_points
            );
            Ok(Filler::Spn(Box::new(predictor)))
        }
    }
}

/// How the experiments train an SPN. Small batches and a larger step than §VII-E's
/// (500, 1e-4): on 1 200 transitions the paper's setting makes two steps per epoch and
/// does not beat "no change" in minutes (gpu-predictor's `shapeservo-train --help`).
///
/// The batch-norm statistics are re-estimated before each validation: with the rollout
/// loss and batches of 32, those the steps left are an average over the last few batches'
/// recorded and predicted shapes, and the sheet's validation loss then jumped from epoch to
/// epoch (16.5, 13.9, 19.3, 15.6 and 14.6 over 5 epochs, against 16.4, 15.5, 11.7, 10.4
/// and 9.9 re-estimated). On the held-out babbling (`shapeservo-experiment rollouts`,
/// seed 99), its SPN's rollouts at h = 1, 5 and 10 came to 0.81, 0.58 and 0.59× the linear
/// model's without, and 0.73, 0.35 and 0.31× with it (5 epochs, the cosine decay both
/// times). The cosine decay ends the training at a small step: on the loop (3 epochs,
/// without the re-estimate) 0.76, 0.73 and 0.78× against 0.75, 0.75 and 0.81× at a fixed
/// rate (experiments/README.md, "Fill").
fn training_options(plan: &TrainingPlan) -> TrainOptions {
    TrainOptions {
        batch_size: 32,
        learning_rate: 1e-3,
        max_epochs: plan.epochs,
        patience: 15,
        plateau_epochs: Some(5),
        cosine_decay: true,
        recalibrate_batch_norm: true,
        max_seconds: plan.seconds,
        rollout_steps: plan.rollout_steps,
        progress: plan.progress,
        seed: 1,
        ..TrainOptions::default()
    }
}

fn train_into(path: &Path, scenario: &ExperimentScenario, sim: &SimScenario, plan: &TrainingPlan) -> anyhow::Result<()> {
    if plan.progress {
        eprintln!(
            "training an SPN for the {} ({} babbling transitions, {} epochs{}); it is kept in {}",
            scenario.object.name(),
            TRAINING_SAMPLES,
            plan.epochs,
            plan.seconds.map(|s| format!(", up to {s:.0} s")).unwrap_or_default(),
            path.display()
        );
    }
    let samples = babbling(scenario, sim)?;
    let package: ModelPackage = shapeservo_gpu_predictor::train(
        &samples,
        &SpnConfig::with_arch(scenario.object.name(), sim.sample_points, plan.arch),
        &training_options(plan),
    )?;
    if let Some(dir) = path.parent() {
        std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    }
    // Write beside and rename, so that an interrupted run never leaves half a package.
    let partial = path.with_extension("spn.partial");
    package.save(&partial)?;
    std::fs::rename(&partial, path).with_context(|| format!("cannot move the package to {}", path.display()))?;
    Ok(())
}
