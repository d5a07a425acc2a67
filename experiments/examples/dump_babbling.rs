//! Writes the camera-edge babbling the experiments train on (seed 7) and the held-out run
//! the rollouts are scored on (seed 99) as JSON, for analysis outside the workspace.
//!
//! `dump_babbling OBJECT OUT_DIR` writes `OUT_DIR/OBJECT-train.json` and
//! `OUT_DIR/OBJECT-held.json`, each a JSON array of gpu-predictor `Sample`s;
//! `experiments/analysis/babbling_models.py` fits least-squares models on them.

use anyhow::Context;
use shapeservo_experiments::{ExperimentScenario, Method, Object};

fn main() -> anyhow::Result<()> {
    let mut args = std::env::args().skip(1);
    let name = args.next().context("usage: dump_babbling OBJECT OUT_DIR")?;
    let object = Object::ALL.into_iter().find(|o| o.name() == name).with_context(|| format!("no object {name}"))?;
    let out = std::path::PathBuf::from(args.next().context("usage: dump_babbling OBJECT OUT_DIR")?);
    std::fs::create_dir_all(&out)?;
    let scenario = ExperimentScenario::paper(object, Method::Cm3);
    let sim = scenario.sim_scenario()?;
    let train = shapeservo_experiments::fill::camera_babbling(&scenario, &sim, shapeservo_experiments::fill::TRAINING_SAMPLES, 7)?;
    let held = shapeservo_experiments::fill::camera_babbling(&scenario, &sim, 300, 99)?;
    std::fs::write(out.join(format!("{}-train.json", object.name())), serde_json::to_vec(&train)?)?;
    std::fs::write(out.join(format!("{}-held.json", object.name())), serde_json::to_vec(&held)?)?;
    Ok(())
}
