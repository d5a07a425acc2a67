//! A model package's training summary: `cargo run -p shapeservo-gpu-predictor --example
//! summary -- FILE.spn [FILE.spn ...]` prints, per package, its file, its object and N, and
//! the summary as stored (epochs, the best one, losses, seconds per epoch and in all).

use anyhow::Context;
use shapeservo_gpu_predictor::ModelPackage;

fn main() -> anyhow::Result<()> {
    let paths: Vec<String> = std::env::args().skip(1).collect();
    anyhow::ensure!(!paths.is_empty(), "usage: summary FILE.spn [FILE.spn ...]");
    for path in paths {
        let package = ModelPackage::load(&path).with_context(|| format!("cannot load {path}"))?;
        let m = &package.metadata;
        let summary = serde_json::json!({
            "file": path,
            "object": m.config.object_kind,
            "n_points": m.config.n_points,
            "training": m.training,
        });
        println!("{}", serde_json::to_string_pretty(&summary)?);
    }
    Ok(())
}
