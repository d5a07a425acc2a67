//! Writes one CM3 run tick by tick as JSON, for analysis outside the workspace: per tick
//! the servo tick, whether the occluder was in the frame, r_k, the command u_k and what the
//! governor let through, the fused points with their visibility and source, and the clear
//! view's points, the planner's phase and its error against the clear view's.
//!
//! `dump_servo OBJECT FILL SEED MODELS_DIR OUT.json [clear]` (FILL: spn, linear, hold or
//! truth; an SPN is trained into MODELS_DIR as the report does, or loaded from there;
//! `clear` runs the same case with no occluder).

use anyhow::Context;
use serde::Serialize;
use shapeservo_experiments::{ExperimentScenario, Fill, Method, Object};

#[derive(Serialize)]
struct Tick {
    seq: u64,
    servo_tick: Option<u64>,
    occluded: bool,
    r: [f64; 3],
    u: [f64; 3],
    applied: [f64; 3],
    fused: Option<Vec<[f64; 3]>>,
    visible: Option<Vec<bool>>,
    filled_from: Option<String>,
    clear: Option<Vec<[f64; 3]>>,
    /// The gripper point's and the fused points' pixels.
    gripper_px: Option<[f64; 2]>,
    fused_px: Option<Vec<Option<[f64; 2]>>>,
    phase: String,
    error: Option<f64>,
    true_error: f64,
}

fn main() -> anyhow::Result<()> {
    const USAGE: &str = "usage: dump_servo OBJECT FILL SEED MODELS_DIR OUT.json [clear]";
    let args: Vec<String> = std::env::args().skip(1).collect();
    anyhow::ensure!(args.len() == 5 || (args.len() == 6 && args[5] == "clear"), "{USAGE}");
    let object = Object::ALL.into_iter().find(|o| o.name() == args[0]).with_context(|| format!("no object {}", args[0]))?;
    let fill: Fill = args[1].parse().map_err(|e| anyhow::anyhow!("{e}"))?;
    let seed: u64 = args[2].parse().context("SEED")?;
    let mut scenario = ExperimentScenario::paper(object, Method::Cm3);
    scenario.fill = fill;
    scenario.seed = seed;
    if args.len() == 6 {
        scenario.occluder = None;
    }
    let options = shapeservo_experiments::report::Options { models_dir: args[3].clone().into(), ..Default::default() };
    let sim = scenario.sim_scenario()?;
    let camera = shapeservo_sim::Camera::new(&sim)?;
    let pixel = |p: nalgebra::Point3<f64>| camera.intrinsics().project(&p).map(|q| [q.x, q.y]);
    let filler = shapeservo_experiments::fill::prepare(&scenario, &sim, &options.plan())?;
    let mut ticks = Vec::new();
    let result = shapeservo_experiments::run::run_observed(&scenario, &filler, None, &mut |t| {
        let usable = t.observation.as_ref().filter(|o| o.usable);
        let (r, u, applied) = (t.robot_position, t.planner.command.velocity_mps, t.applied_mps());
        ticks.push(Tick {
            seq: t.seq,
            servo_tick: t.servo_tick,
            occluded: t.occluded,
            r: [r.x, r.y, r.z],
            u: [u.x, u.y, u.z],
            applied: [applied.x, applied.y, applied.z],
            fused: usable.map(|o| o.points.clone()),
            visible: usable.map(|o| o.visible.clone()),
            filled_from: usable.map(|o| format!("{:?}", o.filled_from)),
            clear: t.clear_points.clone(),
            gripper_px: pixel(camera.extrinsics().camera_from_world * nalgebra::Point3::from(r)),
            fused_px: usable.map(|o| o.points.iter().map(|p| pixel(nalgebra::Point3::from(*p))).collect()),
            phase: format!("{:?}", t.phase()),
            error: t.planner.status.error_norm,
            true_error: t.true_error,
        });
        Ok(())
    })?;
    eprintln!(
        "{} {} seed {seed}: converged {}, T_max {:?}, fill error {:?}",
        object.name(),
        fill.name(),
        result.metrics.converged,
        result.metrics.t_max,
        result.metrics.fill_error_mean_m
    );
    std::fs::write(&args[4], serde_json::to_vec(&ticks)?)?;
    Ok(())
}
