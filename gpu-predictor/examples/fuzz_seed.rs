//! Writes the seed of the `model_package` fuzz target: the body of a package without its
//! SHA-256 trailer, which the target appends. The metadata are an untrained N = 8
//! network's; the weights block holds one small tensor in the same safetensors layout
//! (the whole network's 8 MB would slow every run), so that the parser of the block is
//! reached and loading it fails as a short or mismatched block must.
//!
//!   cargo run -p shapeservo-gpu-predictor --example fuzz_seed -- fuzz/seeds/model_package/untrained-n8

use shapeservo_gpu_predictor::{PredictInput, Sample, SpnConfig};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let path = std::env::args().nth(1).ok_or("usage: fuzz_seed OUT_FILE")?;
    let n = 8;
    let shape = |dz: f64| (0..n).map(|i| [i as f64 * 0.05, 0.0, 0.3 - 0.01 * i as f64 + dz]).collect::<Vec<_>>();
    let canary = Sample { input: PredictInput { c_k: shape(0.0), r_k: [0.4, 0.0, 0.3], u_k: [0.01, 0.0, 0.0] }, c_next: shape(0.001) };
    let mut package = shapeservo_gpu_predictor::train::untrained(&SpnConfig::new("centerline", n), canary, 1, tch::Device::Cpu)?;
    let vs = tch::nn::VarStore::new(tch::Device::Cpu);
    let _bias = vs.root().sub("head").zeros("bias", &[3]);
    package.weights = shapeservo_gpu_predictor::package::encode_weights(&vs)?;
    let bytes = package.to_bytes()?;
    if let Some(parent) = std::path::Path::new(&path).parent() {
        std::fs::create_dir_all(parent)?;
    }
    std::fs::write(&path, &bytes[..bytes.len() - 32])?;
    println!("wrote {} bytes to {path}", bytes.len() - 32);
    Ok(())
}
