//! `shapeservo-train` (also reached as `shapeservo train`): trains an SPN on motor-babbling
//! transitions, from the simulator or from a recording, and writes a model package for
//! `gpu-predictor --model` and `shapeservo model push`. It prints the model's held-out
//! errors beside "no change" and the linear J_c model's, and writes no package that loses
//! to "no change" unless `--force` is given.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;
use clap::Parser;
use shapeservo_gpu_predictor::babbling::{self, babble_parallel, to_samples};
use shapeservo_gpu_predictor::{Arch, DEFAULT_ARCH, LinearJacobian, Predictor, Sample, SpnConfig, TrainOptions, evaluate, train};
use shapeservo_sim::{BabbleSample, Scenario, babble};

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
    /// The network: `paper` (Fig. 49, residual on c̄_k), `linear` (the same network as a
    /// correction of the linear J_c model), `mixed` or `linear-mixed` (a head that mixes
    /// the three resolutions), `affine` (a correction of the affine least-squares model in
    /// c̄_k, r_k and u_k). gpu-predictor/README.md measures them against each other.
    #[arg(long, default_value_t = DEFAULT_ARCH, value_parser = parse_arch)]
    arch: Arch,
    /// ζ_mre of eq. (59); ζ_adv = 1 − ζ_mre, so 1 trains without the discriminator.
    #[arg(long, default_value_t = 0.95)]
    zeta_mre: f64,
    /// Halve the learning rate after this many epochs without a better validation loss
    /// (0 keeps it fixed).
    #[arg(long, default_value_t = 5)]
    plateau_epochs: usize,
    /// Re-estimate the batch-norm statistics over the training split before each epoch's
    /// validation, so that the epoch kept and the package use them (with a rollout loss
    /// they are otherwise the last few batches' mix of recorded and predicted shapes).
    #[arg(long)]
    recalibrate_bn: bool,
    /// Lower the learning rate batch by batch along a half cosine, to nothing at the end
    /// of `--max-epochs` (so set that to the epochs the time allows).
    #[arg(long)]
    cosine_decay: bool,
    /// Train on rollouts of this many steps: each prediction is fed back as the next
    /// step's shape along consecutive transitions, and the loss averages every step's
    /// error (1: the one-step loss of eq. (57)). The README's ablation measures it.
    #[arg(long, default_value_t = 1)]
    rollout_steps: usize,
    /// Keep trained packages in this folder under a hash of everything that decides the
    /// model (scenario, object, architecture, transitions, seed, training settings, this
    /// program's version), and reuse one that is there instead of training again.
    #[arg(long, value_name = "DIR")]
    cache: Option<PathBuf>,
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

fn parse_arch(s: &str) -> Result<Arch, String> {
    s.parse().map_err(|e: shapeservo_gpu_predictor::PredictorError| e.to_string())
}
/// The rollout horizons of the held-out comparison.
const HELD_OUT_HORIZONS: [usize; 3] = [1, 5, 10];

/// Everything that decides what `shapeservo train` writes, for the cache's file name.
#[derive(serde::Serialize)]
struct Recipe<'a> {
    producer: &'static str,
    object: &'a str,
    /// The scenario babbled in, or the SHA-256 of the recording trained on.
    scenario: Option<&'a Scenario>,
    data_sha256: Option<String>,
    arch: &'static str,
    samples: usize,
    seed: u64,
    seconds: f64,
    max_epochs: usize,
    patience: usize,
    learning_rate: f64,
    batch_size: usize,
    zeta_mre: f64,
    plateau_epochs: usize,
    recalibrate_bn: bool,
    /// Left out when off, so that the caches made before it keep their names.
    #[serde(skip_serializing_if = "std::ops::Not::not")]
    cosine_decay: bool,
    /// Left out at 1, so that the caches of one-step models keep their names.
    #[serde(skip_serializing_if = "is_one")]
    rollout_steps: usize,
}

fn is_one(steps: &usize) -> bool {
    *steps == 1
}

fn recipe_hash(recipe: &Recipe<'_>) -> anyhow::Result<String> {
    use sha2::Digest;
    let mut hash = hex::encode(sha2::Sha256::digest(serde_json::to_vec(recipe)?));
    hash.truncate(16);
    Ok(hash)
}

fn mm(m: f64) -> String {
    format!("{:.3}", 1e3 * m)
}

fn print_summary(package: &shapeservo_gpu_predictor::ModelPackage, arch: Arch) -> anyhow::Result<()> {
    let t = &package.metadata.training;
    let config = &package.metadata.config;
    println!(
        "model {} ({}, N = {}, --arch {arch}): {} epochs in {:.0} s (best {})\n\n\
         | held out | SPN (mm per point) | \"no change\" (mm) | linear J_c (mm) |\n|---|---|---|---|\n\
         | validation split, 1 step, {} transitions | {} | {} | {} |",
        package.id()?,
        config.object_kind,
        config.n_points,
        t.epochs_run,
        t.seconds,
        t.best_epoch,
        t.validation_samples,
        mm(t.validation_mean_point_error_m),
        mm(t.validation_no_change_error_m),
        t.validation_linear_error_m.map_or("-".to_owned(), mm),
    );
    Ok(())
}

/// Writes `bytes` beside `path` and renames, so that no reader sees half a package.
fn write_whole(path: &std::path::Path, bytes: &[u8]) -> anyhow::Result<()> {
    if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    }
    let partial = path.with_extension("spn.partial");
    std::fs::write(&partial, bytes).with_context(|| format!("cannot write {}", partial.display()))?;
    std::fs::rename(&partial, path).with_context(|| format!("cannot move the package to {}", path.display()))
}

fn run(cli: Cli) -> anyhow::Result<()> {
    let (kind, shape) = babbling::object(&cli.object)?;
    let data = match &cli.data {
        Some(path) => Some(std::fs::read(path).with_context(|| format!("cannot read {}", path.display()))?),
        None => None,
    };
    let scenario = match (&data, &cli.scenario) {
        (Some(_), _) => None,
        (None, Some(path)) => Some(Scenario::from_json_str(
            &std::fs::read_to_string(path).with_context(|| format!("cannot read {}", path.display()))?,
        )?),
        (None, None) => Some(babbling::default_scenario(kind)),
    };
    if let Some(scenario) = &scenario {
        anyhow::ensure!(scenario.kind() == kind, "the scenario holds a {:?}, not a {}", scenario.kind(), cli.object);
    }

    let cached = match &cli.cache {
        Some(dir) => {
            let recipe = Recipe {
                producer: concat!("shapeservo-gpu-predictor ", env!("CARGO_PKG_VERSION")),
                object: &cli.object,
                scenario: scenario.as_ref(),
                data_sha256: data.as_ref().map(|d| {
                    use sha2::Digest;
                    hex::encode(sha2::Sha256::digest(d))
                }),
                arch: cli.arch.name(),
                samples: if data.is_some() { 0 } else { cli.samples },
                seed: cli.seed,
                seconds: cli.seconds,
                max_epochs: cli.max_epochs,
                patience: cli.patience,
                learning_rate: cli.learning_rate,
                batch_size: cli.batch_size,
                zeta_mre: cli.zeta_mre,
                plateau_epochs: cli.plateau_epochs,
                recalibrate_bn: cli.recalibrate_bn,
                cosine_decay: cli.cosine_decay,
                rollout_steps: cli.rollout_steps,
            };
            Some(dir.join(format!("{}-{}-{}.spn", cli.object, cli.arch.name(), recipe_hash(&recipe)?)))
        }
        None => None,
    };
    if let Some(path) = cached.as_ref().filter(|p| p.exists()) {
        let package = shapeservo_gpu_predictor::ModelPackage::load(path)
            .with_context(|| format!("the cached model {} does not load (delete it to train again)", path.display()))?;
        print_summary(&package, cli.arch)?;
        write_whole(&cli.out, &package.to_bytes()?)?;
        println!("\nreused the cached model {} (same recipe); written to {}", path.display(), cli.out.display());
        return Ok(());
    }

    let mut held_out: Option<Vec<Sample>> = None;
    let raw: Vec<BabbleSample> = match (&data, &scenario) {
        (Some(bytes), _) => serde_json::from_slice(bytes)
            .with_context(|| format!("{} is not a babbling recording", cli.data.as_deref().unwrap_or(std::path::Path::new("-")).display()))?,
        (None, Some(scenario)) => {
            eprintln!("babbling {} transitions in the sim ({:?}, N = {})", cli.samples, kind, scenario.sample_points);
            if cli.held_out > 0 {
                let seed = cli.seed.wrapping_add(HELD_OUT_SEED_OFFSET);
                held_out = Some(to_samples(&babble(scenario, cli.held_out, seed)?));
            }
            babble_parallel(scenario, cli.samples, cli.seed)?
        }
        (None, None) => anyhow::bail!("neither a recording nor a scenario to babble in"),
    };
    anyhow::ensure!(raw.len() >= 10, "{} transitions are too few to train on", raw.len());
    let samples = to_samples(&raw);
    let n = samples[0].input.c_k.len();
    let config = SpnConfig::with_arch(shape, n, cli.arch);
    let options = TrainOptions {
        max_epochs: cli.max_epochs,
        patience: cli.patience,
        max_seconds: Some(cli.seconds),
        progress: true,
        seed: cli.seed,
        learning_rate: cli.learning_rate,
        batch_size: cli.batch_size,
        zeta_mre: cli.zeta_mre,
        plateau_epochs: (cli.plateau_epochs > 0).then_some(cli.plateau_epochs),
        recalibrate_batch_norm: cli.recalibrate_bn,
        cosine_decay: cli.cosine_decay,
        rollout_steps: cli.rollout_steps,
        ..TrainOptions::default()
    };
    let package = train(&samples, &config, &options)?;
    let t = &package.metadata.training;
    print_summary(&package, cli.arch)?;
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
    let bytes = package.to_bytes()?;
    // A model written only because of --force is not kept for others to reuse.
    if let Some(path) = cached.as_ref().filter(|_| !loses) {
        write_whole(path, &bytes)?;
        println!("kept in the cache as {}", path.display());
    }
    write_whole(&cli.out, &bytes)?;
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
