//! CPU inference latency of the SPN at N = 64 (the paper's centerline size),
//! batch 1 and 16: criterion for the mean, then a plain timing loop for p50/p99.
//!
//! `cargo bench -p shapeservo-gpu-predictor --bench inference`
//! Set SPN_BENCH_DEVICE=cuda to run on the GPU (see bench-gpu.sh).
// A benchmark binary: a failed setup should stop it loudly.
#![allow(clippy::expect_used)]

use std::hint::black_box;
use std::time::Instant;

use criterion::{criterion_group, criterion_main, Criterion};
use shapeservo_gpu_predictor::dataset::build_inputs;
use shapeservo_gpu_predictor::train::untrained;
use shapeservo_gpu_predictor::{PredictInput, Predictor, Sample, SpnConfig};
use tch::Device;

const N: usize = 64;

fn device() -> Device {
    match std::env::var("SPN_BENCH_DEVICE").as_deref() {
        Ok("cuda") => Device::Cuda(0),
        _ => Device::Cpu,
    }
}

fn input(shift: f64) -> PredictInput {
    let c_k = (0..N)
        .map(|j| {
            let t = j as f64 / (N - 1) as f64;
            [t * 0.8 + shift, 0.01 * t, -0.2 * (std::f64::consts::PI * t).sin()]
        })
        .collect();
    PredictInput { c_k, r_k: [0.8 + shift, 0.0, 0.0], u_k: [0.01, -0.02, 0.005] }
}

fn predictor() -> Predictor {
    let base = input(0.0);
    let canary = Sample { c_next: base.c_k.clone(), input: base };
    let cfg = SpnConfig::new("cable", N);
    let pkg = untrained(&cfg, canary, 0, device()).expect("package");
    let p = Predictor::from_package(&pkg, device()).expect("load");
    p.warm_up(20).expect("warm up");
    p
}

fn percentiles(label: &str, mut f: impl FnMut(), iters: usize) {
    let mut t = Vec::with_capacity(iters);
    for _ in 0..iters {
        let s = Instant::now();
        f();
        t.push(s.elapsed().as_secs_f64() * 1e3);
    }
    t.sort_by(f64::total_cmp);
    let p50 = t[t.len() / 2];
    let p99 = t[((t.len() as f64 * 0.99) as usize).min(t.len() - 1)];
    println!("SPN_LATENCY {label}: p50 {p50:.3} ms, p99 {p99:.3} ms over {iters} runs");
}

fn bench(c: &mut Criterion) {
    let p = predictor();
    let cfg = p.metadata().config.clone();
    let norm = p.metadata().normalisation.clone();
    for batch in [1usize, 16] {
        let inputs: Vec<PredictInput> = (0..batch).map(|i| input(i as f64 * 0.001)).collect();
        let refs: Vec<&PredictInput> = inputs.iter().collect();
        let x = build_inputs(&refs, &cfg, &norm, device()).expect("inputs");
        c.bench_function(&format!("predict_batch/{batch}"), |b| b.iter(|| black_box(p.predict_batch(&inputs).expect("predict"))));
        c.bench_function(&format!("network_forward/{batch}"), |b| b.iter(|| black_box(p.raw_forward(&x)).size()));
        let iters = if batch == 1 { 500 } else { 200 };
        percentiles(&format!("predict_batch batch {batch}"), || drop(black_box(p.predict_batch(&inputs).expect("predict"))), iters);
        percentiles(&format!("network_forward batch {batch}"), || {
            let m = p.raw_forward(&x);
            // Copy back to the host so GPU timings include the kernels, not just their launch.
            black_box(Vec::<f32>::try_from(m.view([-1])).expect("copy"));
        }, iters);
    }
}

criterion_group! {
    name = benches;
    config = Criterion::default().sample_size(30).measurement_time(std::time::Duration::from_secs(4));
    targets = bench
}
criterion_main!(benches);
