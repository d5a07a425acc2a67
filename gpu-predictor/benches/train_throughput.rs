//! Training throughput of the SPN: samples per second over one epoch of training steps
//! (forward, backward and Adam; with the discriminator's step too at ζ_mre < 1), on
//! motor babbling of the sim's cable (N = 64), for comparison with PyTorch eager on the
//! same network, batch size and machine (`python/bench_train.py`).
//!
//! `cargo bench -p shapeservo-gpu-predictor --bench train_throughput [-- SAMPLES EPOCHS]`
//! Set SPN_BENCH_DEVICE=cuda to train on the GPU (see bench-gpu.sh).
use anyhow::Context;
use shapeservo_gpu_predictor::babbling::{babble_parallel, to_samples};
use shapeservo_gpu_predictor::{train, Arch, SpnConfig, TrainOptions};
use shapeservo_sim::{ObjectKind, Scenario};
use tch::Device;

fn main() -> anyhow::Result<()> {
    // cargo bench passes `--bench`; the numbers are the arguments that parse.
    let numbers: Vec<usize> = std::env::args().skip(1).filter_map(|a| a.parse().ok()).collect();
    let samples = numbers.first().copied().unwrap_or(1000);
    let epochs = numbers.get(1).copied().unwrap_or(3).max(2);
    let device = match std::env::var("SPN_BENCH_DEVICE").as_deref() {
        Ok("cuda") => Device::Cuda(0),
        _ => Device::Cpu,
    };
    let scenario = Scenario::default_for(ObjectKind::Cable);
    let data = to_samples(&babble_parallel(&scenario, samples, 1)?);
    println!(
        "tch (libtorch) training, device {device:?}, {} intra-op threads, N = {}, {samples} transitions (80 % trained on), batch 32",
        tch::get_num_threads(),
        scenario.sample_points
    );
    println!("| network | ζ_mre | epochs timed | samples/s (median epoch) | s per epoch |");
    println!("|---|---|---|---|---|");
    for (arch, zeta_mre) in [(Arch::Paper, 0.95), (Arch::Paper, 1.0), (Arch::Linear, 0.95)] {
        let options = TrainOptions {
            max_epochs: epochs,
            patience: epochs,
            batch_size: 32,
            learning_rate: 1e-3,
            zeta_mre,
            seed: 1,
            device,
            ..TrainOptions::default()
        };
        let package = train(&data, &SpnConfig::with_arch("centerline", scenario.sample_points, arch), &options)?;
        let t = &package.metadata.training;
        // The first epoch warms up libtorch's allocator and kernels.
        let mut timed: Vec<f64> = t.epoch_seconds.iter().skip(1).copied().collect();
        timed.sort_by(f64::total_cmp);
        let median = timed.get(timed.len() / 2).copied().context("no epoch was timed")?;
        // Full batches only: a trailing batch of one is skipped, as batch norm needs two.
        let trained = t.train_samples - usize::from(t.train_samples % 32 == 1);
        println!("| {arch} | {zeta_mre} | {} | {:.0} | {median:.2} |", timed.len(), trained as f64 / median);
    }
    Ok(())
}
