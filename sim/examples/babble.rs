//! Records motor-babbling data (§VII-C) as JSON:
//!
//!     cargo run --release -p shapeservo-sim --example babble -- --kind cable --samples 10000 --seed 1 --out FILE
//!
//! `--scenario FILE.json` replaces the default scenario of `--kind`.

use std::path::PathBuf;
use std::time::Instant;

use anyhow::{Context, Result, bail};
use shapeservo_sim::{ObjectKind, Scenario, babble};

fn main() -> Result<()> {
    let mut args = std::env::args().skip(1);
    let mut kind = ObjectKind::Cable;
    let mut samples = 10_000usize;
    let mut seed = 1u64;
    let mut out: Option<PathBuf> = None;
    let mut scenario_file: Option<PathBuf> = None;
    while let Some(a) = args.next() {
        let mut value = || args.next().with_context(|| format!("{a} needs a value"));
        match a.as_str() {
            "--kind" => {
                let v = value()?;
                kind = ObjectKind::ALL
                    .into_iter()
                    .find(|k| k.name() == v)
                    .with_context(|| format!("unknown kind {v}: cable, loop, sheet or plate"))?;
            }
            "--samples" => samples = value()?.parse()?,
            "--seed" => seed = value()?.parse()?,
            "--out" => out = Some(PathBuf::from(value()?)),
            "--scenario" => scenario_file = Some(PathBuf::from(value()?)),
            other => bail!("unknown argument {other}"),
        }
    }
    let scenario = match scenario_file {
        Some(path) => Scenario::from_json_str(
            &std::fs::read_to_string(&path).with_context(|| format!("reading {}", path.display()))?,
        )?,
        None => Scenario::default_for(kind),
    };
    let started = Instant::now();
    let data = babble(&scenario, samples, seed)?;
    let elapsed = started.elapsed();
    let occluded = data.iter().filter(|s| s.visible_k.iter().any(|v| !v)).count();
    println!(
        "{} samples of {} ({} with occluded points) in {:.2} s",
        data.len(),
        scenario.kind().name(),
        occluded,
        elapsed.as_secs_f64()
    );
    if let Some(path) = out {
        std::fs::write(&path, serde_json::to_vec(&data)?).with_context(|| format!("writing {}", path.display()))?;
        println!("wrote {}", path.display());
    }
    Ok(())
}
