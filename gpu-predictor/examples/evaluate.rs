//! Trains SPNs on motor-babbling data from the simulator and scores them on a
//! separate held-out babbling run against "no change" and a linear point
//! Jacobian, one step ahead and over occluded rollouts of 10, 20 and 50 steps.
//!
//! cargo run --release -p shapeservo-gpu-predictor --example evaluate -- \
//!     [kinds=cable,loop,sheet] [train_samples=1500] [test_samples=300] \
//!     [seconds_per_model=120] [variants=all|best] [out_dir] [learning_rate=1e-4] [batch=500]
//!
//! variants=all trains the four combinations of residual prediction and input
//! normalisation; best trains only residual + normalised.

use std::time::Instant;

use anyhow::{Context, Result};
use shapeservo_gpu_predictor::{
    evaluate, train, LinearJacobian, Predictor, Sample, SpnConfig, TrainOptions,
};
use shapeservo_sim::{babble, BabbleSample, ObjectKind, Scenario};

fn to_samples(raw: &[BabbleSample]) -> Vec<Sample> {
    raw.iter().map(|s| Sample::from_points(&s.c_k, &s.r_k, &s.u_k, &s.c_next)).collect()
}

fn main() -> Result<()> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let arg = |i: usize, d: &str| args.get(i).cloned().unwrap_or_else(|| d.to_string());
    let kinds = arg(0, "cable,loop,sheet");
    let train_n: usize = arg(1, "1500").parse()?;
    let test_n: usize = arg(2, "300").parse()?;
    let seconds: f64 = arg(3, "120").parse()?;
    let variants = arg(4, "all");
    let out_dir = arg(5, "target/spn-eval");
    let learning_rate: f64 = arg(6, "1e-4").parse()?;
    let batch_size: usize = arg(7, "500").parse()?;
    std::fs::create_dir_all(&out_dir)?;
    println!("torch threads {}, device {:?}", tch::get_num_threads(), shapeservo_gpu_predictor::default_device());

    for kind_name in kinds.split(',') {
        let kind = match kind_name {
            "cable" => ObjectKind::Cable,
            "loop" => ObjectKind::Loop,
            "sheet" => ObjectKind::Sheet,
            other => anyhow::bail!("unknown kind {other}"),
        };
        let mut scenario = Scenario::default_for(kind);
        // §VII-C: N = 64 for centerlines and contours, 32 for surfaces.
        if kind == ObjectKind::Sheet {
            scenario.sample_points = 32;
        }
        let t0 = Instant::now();
        let train_data = to_samples(&babble(&scenario, train_n, 1).context("babble train")?);
        let test_data = to_samples(&babble(&scenario, test_n, 2).context("babble test")?);
        println!(
            "\n## {kind_name}: N = {}, {} training transitions (80/20 split inside), {} held-out, babbling took {:.1} s",
            scenario.sample_points,
            train_data.len(),
            test_data.len(),
            t0.elapsed().as_secs_f64()
        );
        let linear = LinearJacobian::fit(&train_data)?;
        let combos: &[(bool, bool)] =
            if variants == "all" { &[(false, false), (false, true), (true, false), (true, true)] } else { &[(true, true)] };
        for &(residual, normalise) in combos {
            let mut cfg = SpnConfig::new(kind_name, scenario.sample_points);
            cfg.residual = residual;
            cfg.normalise = normalise;
            let opts = TrainOptions {
                max_epochs: 10_000,
                patience: 15,
                max_seconds: Some(seconds),
                progress: true,
                seed: 7,
                learning_rate,
                batch_size,
                ..TrainOptions::default()
            };
            let pkg = train(&train_data, &cfg, &opts)?;
            let t = &pkg.metadata.training;
            let path = format!("{out_dir}/{kind_name}-res{}-norm{}.spn", residual as u8, normalise as u8);
            pkg.save(&path)?;
            let predictor = Predictor::from_package(&pkg, shapeservo_gpu_predictor::default_device())?;
            let report = evaluate(&predictor, &linear, &test_data, &[1, 10, 20, 50], 5)?;
            println!(
                "\n### residual={residual} normalise={normalise}: {} epochs in {:.0} s (best {}), lr {}, batch {}, val error {:.3} mm (no change {:.3} mm), {path}\n",
                t.epochs_run,
                t.seconds,
                t.best_epoch,
                t.learning_rate,
                t.batch_size,
                t.validation_mean_point_error_m * 1e3,
                t.validation_no_change_error_m * 1e3
            );
            print!("{}", report.markdown());
        }
    }
    Ok(())
}
