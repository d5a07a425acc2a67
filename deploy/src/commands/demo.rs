//! `shapeservo demo`: in-process, or the distributed stack over Zenoh on loopback.


use anyhow::Context;

use super::beside::run_beside;

pub(crate) fn demo(out: std::path::PathBuf, max_ticks: u64) -> anyhow::Result<()> {
    use shapeservo_deploy::demo;
    let config = demo::DemoConfig { out_dir: out, max_ticks, ..demo::DemoConfig::default() };
    println!(
        "shapeservo demo --in-process: sim cable, virtual D455, extraction + fusion, Table 3 features, RTM + MPC h={}",
        shapeservo_planner::PlannerConfig::default().mpc.horizon
    );
    println!("predictions: none in this mode (hidden points are held; the planner dead-reckons on J)");
    let summary = demo::run(&config, |t| {
        println!(
            "tick {:>4}  {:<12} error {:>10}  visible {:>5.1}%  filled_from {:<10} fallback {}",
            t.tick,
            format!("{:?}", t.phase),
            t.error.map_or("-".to_owned(), |e| format!("{e:.3e}")),
            100.0 * t.visible_fraction,
            t.filled_from,
            if t.fallback { "yes" } else { "no" }
        );
    })?;
    println!(
        "\n{} after {} ticks ({:.1} s simulated): error {:.3e} -> {:.3e} (threshold {:.3e})",
        if summary.converged { "converged" } else { "did not converge" },
        summary.ticks,
        summary.ticks as f64 * demo::PERIOD_S,
        summary.initial_error,
        summary.final_error,
        summary.threshold
    );
    println!(
        "occluded ticks {}, hold-filled ticks {}, fallback ticks {}, unusable frames {}, workspace contacts {}",
        summary.occluded_ticks, summary.hold_ticks, summary.fallback_ticks, summary.unusable_frames, summary.workspace_violations
    );
    println!("run log: {}", summary.run_log.display());
    anyhow::ensure!(summary.converged, "the demo did not converge");
    Ok(())
}

/// The demo's predictor: `gpu-predictor` beside this program, serving `model`, or the
/// demo's own model, trained on first use (about a minute, with a progress bar). None,
/// with a note, when the predictor program is not built.
pub(crate) fn demo_predictor(model: Option<std::path::PathBuf>) -> anyhow::Result<Option<shapeservo_deploy::stack::PredictorProcess>> {
    let exe = std::env::current_exe().context("cannot find this program's path")?;
    let program = exe.with_file_name("gpu-predictor");
    if !program.exists() {
        eprintln!(
            "note: {} is not built, so this demo runs without a predictor (build it with `cargo build --release -p shapeservo-gpu-predictor`)",
            program.display()
        );
        return Ok(None);
    }
    let model = match model {
        Some(path) => {
            anyhow::ensure!(path.exists(), "the model {} does not exist", path.display());
            path
        }
        None => {
            // The trainer keeps its models under a hash of what decides them and reuses one
            // with the same recipe, so this trains on first use (or after the recipe or the
            // trainer changed) and otherwise only copies the cached package.
            let path = std::path::PathBuf::from("runs/models/demo-cable.spn");
            println!("the demo's SPN: 1000 babbling transitions, up to 60 s of training on first use (cached in runs/models/cache)");
            let args: Vec<std::ffi::OsString> =
                ["--object", "cable", "--samples", "1000", "--seconds", "60", "--cache", "runs/models/cache", "--out"]
                    .iter()
                    .map(Into::into)
                    .chain([path.clone().into_os_string()])
                    .collect();
            run_beside("shapeservo-train", "shapeservo-gpu-predictor", &args)?;
            path
        }
    };
    Ok(Some(shapeservo_deploy::stack::PredictorProcess { program, model }))
}

pub(crate) async fn distributed_demo(
    out: std::path::PathBuf,
    max_ticks: u64,
    rate_hz: f64,
    predictor: Option<shapeservo_deploy::stack::PredictorProcess>,
) -> anyhow::Result<()> {
    use shapeservo_deploy::stack;
    anyhow::ensure!(rate_hz.is_finite() && rate_hz > 0.0 && rate_hz <= 100.0, "--rate-hz must be in (0, 100], got {rate_hz}");
    let with_predictor = predictor.is_some();
    let config = stack::StackConfig { out_dir: out, max_ticks, rate_hz, predictor, ..stack::StackConfig::default() };
    println!(
        "shapeservo demo: router + robot edge (sim cable) + camera edge (remote-sim) + planner{}, over Zenoh on 127.0.0.1, {rate_hz} Hz",
        if with_predictor { " + predictor (its own process, CPU)" } else { "" }
    );
    println!(
        "occluder over the cable from {:.1} s to {:.1} s of servoing; {}",
        config.occlusion_servo_s.start,
        config.occlusion_servo_s.end,
        if with_predictor {
            "the predictor's SPN fills the hidden points"
        } else {
            "no predictor in this run, so hidden points are held and the planner dead-reckons on J"
        }
    );
    let summary = stack::run(&config, |t| {
        println!(
            "tick {:>4}  t {:>5.1} s  {:<10} error {:>10}  visible {:>5.1}%  filled_from {:<10} fallback {:<13} model {}",
            t.tick,
            t.sim_time_s,
            format!("{:?}", t.state),
            t.error.map_or("-".to_owned(), |e| format!("{e:.3e}")),
            100.0 * t.visible_fraction,
            t.filled_from,
            format!("{:?}", t.fallback),
            t.model.as_deref().unwrap_or("none")
        );
    })
    .await?;
    let ticks = |t: Option<u64>| t.map_or("-".to_owned(), |t| t.to_string());
    println!(
        "\n{}: error {:.3e} -> {:.3e} (threshold {:.3e})",
        if summary.converged { "converged" } else { "did not converge" },
        summary.initial_error,
        summary.final_error,
        summary.threshold
    );
    println!(
        "T_max {} ticks ({} exploring), t_d {} ticks, t_s {} ticks, d_eff {:.1} mm; occluded ticks {}, filled from a prediction {}, fallback ticks {}, status gaps {}",
        summary.t_max_ticks,
        summary.exploration_ticks,
        ticks(summary.t_d_ticks),
        ticks(summary.t_s_ticks),
        1e3 * summary.d_eff_m,
        summary.occluded_ticks,
        summary.prediction_filled_ticks,
        summary.fallback_ticks,
        summary.missing_status_ticks
    );
    println!("run log: {}", summary.run_log.display());
    if let Some(plot) = &summary.plot {
        println!("plot: {}", plot.display());
    }
    anyhow::ensure!(summary.converged, "the demo did not converge");
    Ok(())
}
