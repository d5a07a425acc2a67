//! The SPN ablation of gpu-predictor/README.md: variants of the network and of its
//! training, each trained on motor babbling in the simulator and scored on a held-out
//! babbling run (another seed) by rollouts of 1, 5, 10 and 20 steps against "no change"
//! and the linear J_c model fitted on the same training transitions. Each cell of the
//! table is SPN / linear J_c / "no change" in mm per point, and SPN ÷ linear.
//!
//! cargo run --profile test -p shapeservo-gpu-predictor --example ablation -- \
//!     OBJECTS SECONDS VARIANTS [OUT.md] [HELD_OUT_SEED]
//!
//! OBJECTS: comma-separated cable, loop, sheet. SECONDS: each model's training budget.
//! VARIANTS: comma-separated names from the list printed by `--list` (e.g.
//! `paper,linear,linear-n3000`), or `all`.

use std::io::Write;
use std::time::Instant;

use anyhow::{Context, Result};
use shapeservo_gpu_predictor::babbling::{self, babble_parallel, to_samples};
use shapeservo_gpu_predictor::{evaluate, train, Arch, LinearJacobian, Predictor, SpnConfig, TrainOptions};
use shapeservo_sim::babble;

/// The held-out run's seed, apart from every training chunk's.
const HELD_OUT_SEED: u64 = 1_000_004;
const HELD_OUT_SAMPLES: usize = 300;
const HORIZONS: [usize; 4] = [1, 5, 10, 20];

#[derive(Clone, Debug)]
struct Variant {
    name: String,
    arch: Arch,
    samples: usize,
    zeta_mre: f64,
    plateau_epochs: Option<usize>,
    recalibrate_bn: bool,
    rollout_steps: usize,
}

fn variants() -> Vec<Variant> {
    let base = |name: &str, arch: Arch| Variant {
        name: name.into(),
        arch,
        samples: 1000,
        zeta_mre: 0.95,
        plateau_epochs: Some(5),
        recalibrate_bn: false,
        rollout_steps: 1,
    };
    let mut v: Vec<Variant> = Arch::ALL.iter().map(|&a| base(a.name(), a)).collect();
    for arch in [Arch::Paper, Arch::Linear] {
        let n = arch.name();
        v.push(Variant { samples: 3000, ..base(&format!("{n}-n3000"), arch) });
        v.push(Variant { samples: 10_000, ..base(&format!("{n}-n10000"), arch) });
        v.push(Variant { plateau_epochs: None, ..base(&format!("{n}-fixed-lr"), arch) });
        v.push(Variant { recalibrate_bn: true, ..base(&format!("{n}-bn-recal"), arch) });
        v.push(Variant { zeta_mre: 1.0, ..base(&format!("{n}-no-adv"), arch) });
        for steps in [3, 5, 10] {
            v.push(Variant { rollout_steps: steps, ..base(&format!("{n}-rollout{steps}"), arch) });
        }
    }
    v
}

fn main() -> Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let all = variants();
    if args.first().map(String::as_str) == Some("--list") {
        for v in &all {
            println!("{}", v.name);
        }
        return Ok(());
    }
    anyhow::ensure!(args.len() >= 3, "usage: ablation OBJECTS SECONDS VARIANTS [OUT.md] (or --list)");
    let seconds: f64 = args[1].parse().context("SECONDS")?;
    let chosen: Vec<Variant> = if args[2] == "all" {
        all.clone()
    } else {
        args[2]
            .split(',')
            .map(|name| all.iter().find(|v| v.name == name).cloned().with_context(|| format!("no variant {name}")))
            .collect::<Result<_>>()?
    };
    let mut out: Box<dyn Write> = match args.get(3).filter(|p| p.as_str() != "-") {
        Some(path) => Box::new(std::fs::OpenOptions::new().create(true).append(true).open(path)?),
        None => Box::new(std::io::stdout()),
    };
    eprintln!("torch threads {}, device {:?}", tch::get_num_threads(), shapeservo_gpu_predictor::default_device());
    for object in args[0].split(',') {
        let (kind, shape) = babbling::object(object)?;
        let scenario = babbling::default_scenario(kind);
        let most = chosen.iter().map(|v| v.samples).max().unwrap_or(1000);
        let t0 = Instant::now();
        let data = to_samples(&babble_parallel(&scenario, most, 1)?);
        let held_out_seed = args.get(4).map(|s| s.parse()).transpose().context("HELD_OUT_SEED")?.unwrap_or(HELD_OUT_SEED);
        let held_out = to_samples(&babble(&scenario, HELD_OUT_SAMPLES, held_out_seed)?);
        eprintln!("{object}: babbled {most} + {HELD_OUT_SAMPLES} transitions in {:.1} s", t0.elapsed().as_secs_f64());
        for v in &chosen {
            let train_set = &data[..v.samples];
            let options = TrainOptions {
                max_epochs: 10_000,
                patience: 15,
                max_seconds: Some(seconds),
                seed: 1,
                learning_rate: 1e-3,
                batch_size: 32,
                zeta_mre: v.zeta_mre,
                plateau_epochs: v.plateau_epochs,
                recalibrate_batch_norm: v.recalibrate_bn,
                rollout_steps: v.rollout_steps,
                ..TrainOptions::default()
            };
            let package = train(train_set, &SpnConfig::with_arch(shape, scenario.sample_points, v.arch), &options)?;
            let t = &package.metadata.training;
            let predictor = Predictor::from_package(&package, shapeservo_gpu_predictor::default_device())?;
            let linear = LinearJacobian::fit(train_set)?;
            let report = evaluate(&predictor, &linear, &held_out, &HORIZONS, 1)?;
            let cells: Vec<String> = report
                .rows
                .iter()
                .map(|r| {
                    format!(
                        "{:.3} / {:.3} / {:.3} ({:.2}×)",
                        r.spn_m * 1e3,
                        r.linear_m * 1e3,
                        r.no_change_m * 1e3,
                        r.spn_m / r.linear_m
                    )
                })
                .collect();
            writeln!(
                out,
                "| {object} | {} | {} | {} ({}) | {:.0} | {} |",
                v.name,
                v.samples,
                t.epochs_run,
                t.best_epoch,
                t.seconds,
                cells.join(" | ")
            )?;
            out.flush()?;
        }
    }
    Ok(())
}
