//! `shapeservo-experiment` (also reached as `shapeservo experiment`): the paper's evaluation
//! on the simulated world.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;
use clap::{Parser, Subcommand};
use shapeservo_experiments::{features, jacobian};
use shapeservo_experiments::report::{self, Options, SweepGrid};
use shapeservo_experiments::{ExperimentScenario, Method, Object};

/// Runs scenario files, or the paper's experiments with `--all`.
#[derive(Debug, Parser)]
#[command(name = "shapeservo-experiment", version, args_conflicts_with_subcommands = true)]
struct Cli {
    /// Scenario files (JSON) to run, one after the other.
    #[arg(value_name = "SCENARIO.json")]
    scenarios: Vec<PathBuf>,
    /// Everything: Exp1–Exp4 × CM1–CM4, Fig. 23, the SPN rollouts and Fig. 16, with a
    /// report that checks the paper's findings.
    #[arg(long)]
    all: bool,
    #[command(flatten)]
    common: Common,
    #[command(subcommand)]
    command: Option<Command>,
}

#[derive(Debug, clap::Args)]
struct Common {
    /// Where results go.
    #[arg(long, global = true, default_value = "runs/experiments")]
    out: PathBuf,
    /// Where trained SPNs are cached (and looked up).
    #[arg(long, global = true, default_value = "runs/models")]
    models: PathBuf,
    /// Epochs of one SPN's training when none is cached (the best one is kept). A count,
    /// not a time, so that the same command trains the same model on a loaded machine.
    #[arg(long, global = true, default_value_t = shapeservo_experiments::fill::TRAINING_EPOCHS)]
    train_epochs: usize,
    /// Also stop a training after this many seconds (an epoch that has begun finishes);
    /// the model then depends on the machine's speed and load.
    #[arg(long, global = true)]
    train_seconds: Option<f64>,
    /// Steps of the SPN's training loss when none is cached: each prediction is fed back
    /// along consecutive transitions, and the loss averages the steps' errors (1: one step).
    #[arg(long, global = true, default_value_t = shapeservo_experiments::fill::ROLLOUT_STEPS)]
    train_rollout_steps: usize,
    /// The network an SPN is trained as when none is cached (gpu-predictor's `--arch`).
    #[arg(long, global = true, default_value_t = shapeservo_experiments::fill::DEFAULT_ARCH)]
    train_arch: shapeservo_gpu_predictor::Arch,
    /// No progress bar.
    #[arg(long, global = true)]
    quiet: bool,
    /// `--all`: run every experiment with seeds 1..=N.
    #[arg(long, global = true, default_value_t = 5)]
    seeds: u64,
    /// `--all`: runs at once, each on its own thread.
    #[arg(long, global = true, default_value_t = 2)]
    jobs: usize,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// One of the paper's experiments by name: the object and the method.
    Paper {
        #[arg(long, default_value = "cable")]
        object: String,
        #[arg(long, default_value = "cm3")]
        method: String,
        /// What fills the hidden points: spn, linear or hold (default: the experiment's).
        #[arg(long)]
        fill: Option<String>,
        #[arg(long)]
        seed: Option<u64>,
        /// No occluder: the clear-view run to compare an occluded one with.
        #[arg(long)]
        clear: bool,
        /// Fill hidden points with the prediction as it is, without shifting them by the
        /// seen points' offsets at the visibility boundary.
        #[arg(long)]
        no_boundary_correction: bool,
        /// For which shapes predicted fills are shifted by the boundary offsets too, not
        /// only held ones: none, surfaces or all; absent: the camera edge's default.
        #[arg(long, value_name = "WHICH")]
        correct_predictions: Option<shapeservo_edge_camera::PredictionShift>,
        /// Fade the boundary correction over this length from the seen points, m.
        #[arg(long, value_name = "M")]
        correction_length: Option<f64>,
        /// Resample fused curves along their length (true) or not (false); absent: the
        /// camera edge's default.
        #[arg(long, value_name = "BOOL")]
        resample: Option<bool>,
        /// Resample fused curves to the length last seen in full (true) or along their
        /// own length (false); absent: the camera edge's default.
        #[arg(long, value_name = "BOOL")]
        keep_length: Option<bool>,
        /// Begin (end) fused curves where their own ends were seen (true) or where the
        /// registered prior does (false); absent: the camera edge's default.
        #[arg(long, value_name = "BOOL")]
        anchor_ends: Option<bool>,
    },
    /// The SPN's open-loop rollouts (1, 5, 10 and 20 steps) on a held-out babbling run,
    /// against hold and the linear J_c: the report's §VII-E table alone.
    Rollouts {
        /// Objects (cable, loop and sheet when none is given).
        #[arg(long = "object")]
        objects: Vec<String>,
    },
    /// Fig. 23 only: the Jacobian estimators on babbling data.
    Jacobian {
        #[arg(long, default_value_t = 200)]
        steps: usize,
    },
    /// Fig. 16 only: the fitting study on the sim's shapes.
    Fitting {
        #[arg(long, default_value_t = 40)]
        shapes: usize,
    },
    /// Whether each object's servo features can be servoed on: their noise with the
    /// gripper still, and how well 1 mm steps follow a locally fitted Ĵ.
    Features {
        /// Objects to study (all four when none is given).
        #[arg(long = "object")]
        objects: Vec<String>,
        #[arg(long, default_value_t = 1)]
        seeds: u64,
        /// Scales the camera's depth noise (0: noise-free depth).
        #[arg(long, default_value_t = 1.0)]
        noise_scale: f64,
        /// Fit the sim's true points instead of the camera edge's.
        #[arg(long)]
        truth: bool,
    },
    /// The robustness sweep over stiffness, size, occluder size and seed.
    Sweep {
        #[arg(long, default_value = "cable")]
        object: String,
        /// Two values per axis and one seed instead of three values and two seeds.
        #[arg(long)]
        quick: bool,
    },
}

fn object(name: &str) -> anyhow::Result<Object> {
    Object::ALL
        .into_iter()
        .find(|o| o.name() == name)
        .with_context(|| format!("unknown object {name:?}: cable, loop, sheet or plate"))
}

fn print_run(r: &shapeservo_experiments::RunResult, dir: &std::path::Path) {
    let m = &r.metrics;
    println!(
        "{}: {} {}: converged {}, T_max {} (then waited {} for the view), t_d {:?}, t_s {:?}, d_eff {:.1} mm, error {:.3e} -> {:.3e}, workspace violations {}; {}",
        r.scenario.name,
        r.scenario.object.experiment(),
        r.scenario.method.label(),
        m.converged,
        m.t_max,
        m.waited_for_view,
        m.t_d,
        m.t_s,
        m.d_eff_m * 1e3,
        m.initial_error,
        m.final_error,
        m.workspace_violations,
        dir.join(&r.scenario.name).display()
    );
}

fn main_inner(cli: Cli) -> anyhow::Result<()> {
    anyhow::ensure!(cli.common.train_seconds.is_none_or(|s| s > 0.0), "--train-seconds must be positive");
    anyhow::ensure!(cli.common.train_epochs > 0, "--train-epochs must be at least 1");
    let options = Options {
        out_dir: cli.common.out.clone(),
        models_dir: cli.common.models.clone(),
        train_epochs: cli.common.train_epochs,
        train_seconds: cli.common.train_seconds,
        train_rollout_steps: cli.common.train_rollout_steps,
        train_arch: cli.common.train_arch,
        progress: !cli.common.quiet,
        seeds: (1..=cli.common.seeds).collect(),
        jobs: cli.common.jobs,
    };
    match cli.command {
        Some(Command::Paper { object: o, method, fill, seed, clear, no_boundary_correction, correct_predictions, correction_length, resample, keep_length, anchor_ends }) => {
            let mut scenario = ExperimentScenario::paper(object(&o)?, method.parse()?);
            if let Some(fill) = &fill {
                scenario.fill = fill.parse()?;
            }
            if let Some(seed) = seed {
                scenario.seed = seed;
            }
            if clear {
                scenario.occluder = None;
            }
            scenario.boundary_correction = !no_boundary_correction;
            scenario.boundary_correction_length_m = correction_length;
            scenario.resample_fused = resample;
            scenario.keep_length = keep_length;
            scenario.correct_predictions = correct_predictions;
            scenario.anchor_seen_ends = anchor_ends;
            // The variations run side by side in one output folder.
            let suffix: String = [
                fill.is_some().then(|| format!("-{}", scenario.fill.name())),
                seed.map(|s| format!("-s{s}")),
                clear.then(|| "-clear".to_owned()),
                no_boundary_correction.then(|| "-raw".to_owned()),
                correct_predictions.map(|c| format!("-shift-{}", c.name())),
                correction_length.map(|l| format!("-fade{}mm", (l * 1e3).round())),
                resample.map(|r| if r { "-resampled".to_owned() } else { "-unresampled".to_owned() }),
                keep_length.map(|k| if k { "-kept-length".to_owned() } else { "-own-length".to_owned() }),
                anchor_ends.map(|a| if a { "-anchored".to_owned() } else { "-unanchored".to_owned() }),
            ]
            .into_iter()
            .flatten()
            .collect();
            scenario.name.push_str(&suffix);
            let r = report::run_scenario(&scenario, &options)?;
            print_run(&r, &options.out_dir);
        }
        Some(Command::Rollouts { objects }) => {
            let objects = if objects.is_empty() {
                vec![Object::Cable, Object::Loop, Object::Sheet]
            } else {
                objects.iter().map(|o| object(o)).collect::<anyhow::Result<Vec<_>>>()?
            };
            for o in objects {
                println!("\n{} (seed 99, 300 held-out transitions):\n", o.name());
                print!("{}", report::spn_rollouts(o, &options)?.markdown());
            }
        }
        Some(Command::Jacobian { steps }) => {
            std::fs::create_dir_all(&options.out_dir)?;
            let studies = [Object::Cable, Object::Loop, Object::Sheet]
                .into_iter()
                .map(|o| jacobian::study(o, steps, 5))
                .collect::<anyhow::Result<Vec<_>>>()?;
            let png = options.out_dir.join("fig23.png");
            shapeservo_experiments::plot::fig23(&studies, &png)?;
            print!("{}", jacobian::markdown(&studies));
            println!("wrote {}", png.display());
        }
        Some(Command::Fitting { shapes }) => {
            let rows = report::fitting_study(shapes)?;
            print!("{}", shapeservo_shape::study::markdown_table(&rows));
        }
        Some(Command::Features { objects, seeds, noise_scale, truth }) => {
            let objects = if objects.is_empty() {
                Object::ALL.to_vec()
            } else {
                objects.iter().map(|o| object(o)).collect::<anyhow::Result<Vec<_>>>()?
            };
            println!("| object | seed | p | ‖s*−s_0‖ | still RMS ‖s−s̄‖ | share of the task | corr(Δs, Ĵu) | steps | κ(Ĵ) | Ĵ⁺(s*−s_0) off the offset |");
            println!("|---|---|---|---|---|---|---|---|---|---|");
            for o in objects {
                for seed in 1..=seeds {
                    let s = features::stability(o, seed, &features::StudyConfig { noise_scale, truth, ..Default::default() })?;
                    println!(
                        "| {} | {} | {} | {:.3e} | {:.3e} | {:.2} % | {:.3} | {} | {:.1} | {:.0}° |",
                        o.name(),
                        seed,
                        s.features,
                        s.task_norm,
                        s.static_rms,
                        100.0 * s.static_fraction,
                        s.step_correlation,
                        s.scored_steps,
                        s.jacobian_condition,
                        s.first_step_angle_deg
                    );
                }
            }
        }
        Some(Command::Sweep { object: o, quick }) => {
            let grid = if quick {
                SweepGrid {
                    object: object(&o)?,
                    stiffness: vec![0.5, 2.0],
                    sizes: vec![0.9, 1.1],
                    occluder_sizes: vec![0.05, 0.09],
                    seeds: vec![1],
                    methods: Method::ALL.to_vec(),
                    max_ticks: 300,
                }
            } else {
                SweepGrid {
                    object: object(&o)?,
                    stiffness: vec![0.5, 1.0, 2.0],
                    sizes: vec![0.9, 1.0, 1.1],
                    occluder_sizes: vec![0.05, 0.07, 0.09],
                    seeds: vec![1, 2],
                    methods: Method::ALL.to_vec(),
                    max_ticks: 300,
                }
            };
            let cells = report::sweep(&grid, &options)?;
            let ok = cells.iter().filter(|c| c.converged).count();
            println!("{ok}/{} runs converged; {}", cells.len(), options.out_dir.join("sweep.md").display());
        }
        None if cli.all => {
            let summary = report::run_all(&options, &Object::ALL, &Method::ALL)?;
            for c in &summary.claims {
                println!("[{}] {}: {}", if c.holds { "holds" } else { "FAILS" }, c.claim, c.evidence.trim());
            }
            println!("report: {}", summary.report.display());
        }
        None => {
            anyhow::ensure!(!cli.scenarios.is_empty(), "give scenario files, --all, or a subcommand (see --help)");
            for path in &cli.scenarios {
                let scenario = ExperimentScenario::from_file(path)?;
                let r = report::run_scenario(&scenario, &options)?;
                print_run(&r, &options.out_dir);
            }
        }
    }
    Ok(())
}

fn main() -> ExitCode {
    shapeservo_protocol::session::init_logging("warn");
    match main_inner(Cli::parse()) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}
