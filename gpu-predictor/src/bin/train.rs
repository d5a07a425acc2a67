//! `shapeservo-train` (also reached as `shapeservo train`): trains an SPN on motor-babbling
//! transitions, from the simulator or from a recording, and writes a model package for
//! `gpu-predictor --model` and `shapeservo model push`. It prints the model's held-out
//! errors beside "no change" and the linear J_c model's, and writes no package that loses
//! to "no change" unless `--force` is given.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;
use clap::Parser;
use shapeservo_gpu_predictor::{LinearJacobian, Predictor, Sample, SpnConfig, TrainOptions, evaluate, train};
use shapeservo_sim::{BabbleSample, ObjectKind, Scenario, babble};

/// Trains the shape prediction network (§IV) and writes a model package.
#[derive(Debug, Parser)]
#[command(name = "shapeservo-train", version)]
struct Cli {
    /// The object: cable (centerline, N = 64), loop (contour, N = 64) or sheet (surface, N = 32).
    #[arg(long, default_value = "cable")]
    object: String,
    /// Babble this many transitions in the simulator (ignored with --data).
    #[arg(long, default_value_t = 1000)]
    samples: usize,
    /// A babbling recording instead (JSON, as `cargo run -p shapeservo-sim --example babble` writes it).
    #[arg(long, value_name = "FILE.json")]
    data: Option<PathBuf>,
    /// The sim scenario to babble in; the object's default when absent.
    #[arg(long, value_name = "FILE.json")]
    scenario: Option<PathBuf>,
    /// Seed of the babbling and of the training.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Stop after this much training time (the best epoch is kept).
    #[arg(long, default_value_t = 600.0)]
    seconds: f64,
    #[arg(long, default_value_t = 10_000)]
    max_epochs: usize,
    /// Stop after this many epochs without a better validation loss.
    #[arg(long, default_value_t = 15)]
    patience: usize,
    /// Adam's learning rate. §VII-E uses 1e-4 with batches of 500, which on a
    /// thousand transitions is two steps per epoch: in a minute on two cores that trained
    /// a cable SPN to 0.472 mm per point against 0.456 mm for "no change"; 1e-3 with
    /// batches of 32 reached 0.085 mm in the same minute.
    #[arg(long, default_value_t = 1e-3)]
    learning_rate: f64,
    /// Batch size (§VII-E: 500; see --learning-rate).
    #[arg(long, default_value_t = 32)]
    batch_size: usize,
    /// Babble this many more transitions with another seed (sim only) and roll the model
    /// out on them at h = 1, 5 and 10 beside the baselines; 0 leaves it out.
    #[arg(long, default_value_t = 200)]
    held_out: usize,
    /// Write the package even if it predicts worse than "no change" on the validation split.
    #[arg(long)]
    force: bool,
    /// Where the package goes.
    #[arg(long, value_name = "FILE.spn")]
    out: PathBuf,
}

/// Seeds the held-out babbling run apart from the training one.
const HELD_OUT_SEED_OFFSET: u64 = 1_000_003;
/// The rollout horizons of the held-out comparison.
const HELD_OUT_HORIZONS: [usize; 3] = [1, 5, 10];

fn run(cli: Cli) -> anyhow::Result<()> {
    let (kind, shape) = match cli.object.as_str() {
        "cable" => (ObjectKind::Cable, "centerline"),
        "loop" => (ObjectKind::Loop, "contour"),
        "sheet" => (ObjectKind::Sheet, "surface"),
        other => anyhow::bail!("unknown object {other:?}: cable, loop or sheet"),
    };
    let to_samples = |raw: &[BabbleSample]| -> Vec<Sample> {
        raw.iter().map(|s| Sample::from_points(&s.c_k, &s.r_k, &s.u_k, &s.c_next)).collect()
    };
    let mut held_out: Option<Vec<Sample>> = None;
    let raw: Vec<BabbleSample> = match &cli.data {
        Some(path) => {
            let bytes = std::fs::read(path).with_context(|| format!("cannot read {}", path.display()))?;
            serde_json::from_slice(&bytes).with_context(|| format!("{} is not a babbling recording", path.display()))?
        }
        None => {
            let mut scenario = match &cli.scenario {
                Some(path) => Scenario::from_json_str(
                    &std::fs::read_to_string(path).with_context(|| format!("cannot read {}", path.display()))?,
                )?,
                None => Scenario::default_for(kind),
            };
            anyhow::ensure!(scenario.kind() == kind, "the scenario holds a {:?}, not a {}", scenario.kind(), cli.object);
            // §VII-C: N = 64 for curves, 32 for surfaces.
            if cli.scenario.is_none() && kind == ObjectKind::Sheet {
                scenario.sample_points = 32;
            }
            eprintln!("babbling {} transitions in the sim ({:?}, N = {})", cli.samples, kind, scenario.sample_points);
            if cli.held_out > 0 {
                let seed = cli.seed.wrapping_add(HELD_OUT_SEED_OFFSET);
                held_out = Some(to_samples(&babble(&scenario, cli.held_out, seed)?));
            }
            babble(&scenario, cli.samples, cli.seed)?
        }
    };
    anyhow::ensure!(raw.len() >= 10, "{} transitions are too few to train on", raw.len());
    let samples = to_samples(&raw);
    let n = samples[0].input.c_k.len();
    let config = SpnConfig::new(shape, n);
    let options = TrainOptions {
        max_epochs: cli.max_epochs,
        patience: cli.patience,
        max_seconds: Some(cli.seconds),
        progress: true,
        seed: cli.seed,
        learning_rate: cli.learning_rate,
        batch_size: cli.batch_size,
        ..TrainOptions::default()
    };
    let package = train(&samples, &config, &options)?;
    let t = &package.metadata.training;
    let id = package.id()?;
    let mm = |m: f64| format!("{:.3}", 1e3 * m);
    println!(
        "model {id} ({shape}, N = {n}): {} epochs in {:.0} s (best {})\n\n\
         | held out | SPN (mm per point) | \"no change\" (mm) | linear J_c (mm) |\n|---|---|---|---|\n\
         | validation split, 1 step, {} transitions | {} | {} | {} |",
        t.epochs_run,
        t.seconds,
        t.best_epoch,
        t.validation_samples,
        mm(t.validation_mean_point_error_m),
        mm(t.validation_no_change_error_m),
        t.validation_linear_error_m.map_or("-".to_owned(), mm),
    );
    if let Some(trajectory) = &held_out {
        let predictor = Predictor::from_package(&package, shapeservo_gpu_predictor::default_device())?;
        let report = match LinearJacobian::fit(&samples) {
            Ok(linear) => evaluate(&predictor, &linear, trajectory, &HELD_OUT_HORIZONS, 1)?.rows,
            Err(error) => {
                eprintln!("no held-out rollout: {error}");
                Vec::new()
            }
        };
        for row in &report {
            println!(
                "| babbling seed {}, {} rollouts of {} steps | {} | {} | {} |",
                cli.seed.wrapping_add(HELD_OUT_SEED_OFFSET),
                row.rollouts,
                row.horizon,
                mm(row.spn_m),
                mm(row.no_change_m),
                mm(row.linear_m)
            );
        }
    }
    println!();
    let loses = t.validation_mean_point_error_m >= t.validation_no_change_error_m;
    if loses && !cli.force {
        anyhow::bail!(
            "the model predicts worse than \"no change\" on the validation split ({} mm against {} mm per point); \
             nothing written (train longer or on more transitions, or pass --force to write it anyway)",
            mm(t.validation_mean_point_error_m),
            mm(t.validation_no_change_error_m)
        );
    }
    package.save(&cli.out).with_context(|| format!("cannot write {}", cli.out.display()))?;
    if loses {
        println!("written to {} although it loses to \"no change\" (--force)", cli.out.display());
    } else {
        println!("written to {}", cli.out.display());
    }
    Ok(())
}

fn main() -> ExitCode {
    match run(Cli::parse()) {
        Ok(()) => ExitCode::SUCCESS,
        Err(error) => {
            eprintln!("shapeservo-train: {error:#}");
            ExitCode::FAILURE
        }
    }
}
