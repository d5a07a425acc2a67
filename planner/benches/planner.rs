//! Latency of the planner's per-tick work at the paper's sizes (p = 18).
#![allow(missing_docs, non_snake_case)]

use std::hint::black_box;
use std::time::Duration;

use criterion::{BatchSize, Criterion, criterion_group, criterion_main};
use nalgebra::{DVector, Vector3};
use shapeservo_planner::config::WorkspaceBounds;
use shapeservo_planner::{
    Broyden, BroydenConfig, Clock, ControlCore, FeatureSource, Iem, IemConfig, Jacobian,
    JacobianEstimator, ManualClock, Mpc, MpcConfig, MpcFormulation, Observation, PlannerConfig,
    Rtm, RtmConfig, TickInput, Ukf, UkfConfig,
};

const P: usize = 18;
const DT: f64 = 0.1;

/// Deterministic pseudo-random numbers in [-1, 1] (no RNG dependency).
fn lcg(seed: &mut u64) -> f64 {
    *seed = seed
        .wrapping_mul(6364136223846793005)
        .wrapping_add(1442695040888963407);
    ((*seed >> 11) as f64 / (1u64 << 53) as f64) * 2.0 - 1.0
}

fn jacobian(seed: &mut u64) -> Jacobian {
    Jacobian::from_fn(P, |i, j| lcg(seed) + if i % 3 == j { 1.0 } else { 0.0 })
}

fn pairs(J: &Jacobian, n: usize, seed: &mut u64) -> Vec<(DVector<f64>, Vector3<f64>)> {
    (0..n)
        .map(|_| {
            let dr = Vector3::new(lcg(seed), lcg(seed), lcg(seed)) * 0.001;
            let noise = DVector::from_fn(P, |_, _| lcg(seed) * 1e-6);
            (J * dr + noise, dr)
        })
        .collect()
}

fn estimators(c: &mut Criterion) {
    let mut seed = 1;
    let J = jacobian(&mut seed);
    let data = pairs(&J, 64, &mut seed);
    let warm = |est: &mut dyn JacobianEstimator| {
        for (ds, dr) in &data[..20] {
            let _ = est.update(ds, dr);
        }
    };
    let mut rtm = Rtm::new(RtmConfig::default(), &J * 0.8).expect("rtm");
    warm(&mut rtm);
    let mut broyden = Broyden::new(BroydenConfig::default(), &J * 0.8).expect("broyden");
    warm(&mut broyden);
    let mut iem = Iem::new(IemConfig::default(), &J * 0.8).expect("iem");
    warm(&mut iem);
    let mut ukf = Ukf::new(UkfConfig::default(), &J * 0.8).expect("ukf");
    warm(&mut ukf);

    let mut group = c.benchmark_group("estimator_update_p18");
    let mut k = 20;
    group.bench_function("rtm_eta10", |b| {
        b.iter_batched(
            || rtm.clone(),
            |mut est| {
                k = (k + 1) % data.len();
                black_box(est.update(&data[k].0, &data[k].1))
            },
            BatchSize::SmallInput,
        )
    });
    group.bench_function("broyden", |b| {
        b.iter_batched(
            || broyden.clone(),
            |mut est| black_box(est.update(&data[30].0, &data[30].1)),
            BatchSize::SmallInput,
        )
    });
    group.bench_function("iem_w10", |b| {
        b.iter_batched(
            || iem.clone(),
            |mut est| black_box(est.update(&data[30].0, &data[30].1)),
            BatchSize::SmallInput,
        )
    });
    group.bench_function("ukf", |b| {
        b.iter_batched(
            || ukf.clone(),
            |mut est| black_box(est.update(&data[30].0, &data[30].1)),
            BatchSize::SmallInput,
        )
    });
    group.finish();
}

fn mpc(c: &mut Criterion) {
    let mut seed = 2;
    let J = jacobian(&mut seed);
    let targets: Vec<DVector<f64>> = (0..16)
        .map(|_| DVector::from_fn(P, |_, _| lcg(&mut seed) * 0.05))
        .collect();
    let s = DVector::from_fn(P, |_, _| lcg(&mut seed) * 0.05);
    let ws = WorkspaceBounds {
        min_m: [-0.01; 3],
        max_m: [0.01; 3],
    };
    let mut group = c.benchmark_group("mpc_solve_p18");
    for (horizon, formulation) in [
        (5usize, MpcFormulation::Banded),
        (15, MpcFormulation::Banded),
        (5, MpcFormulation::Condensed),
        (15, MpcFormulation::Condensed),
    ] {
        let cfg = MpcConfig {
            horizon,
            formulation,
            workspace: Some(ws.clone()),
            ..MpcConfig::default()
        };
        let mut mpc = Mpc::new(cfg, P, DT).expect("mpc");
        let r = Vector3::new(0.004, -0.002, 0.0);
        let _ = mpc.solve(&J, &s, &targets[0], &r);
        let mut k = 0;
        let name = format!(
            "h{horizon}_workspace_{}",
            match formulation {
                MpcFormulation::Banded => "banded",
                MpcFormulation::Condensed => "condensed",
            }
        );
        group.bench_function(name, |b| {
            b.iter(|| {
                k = (k + 1) % targets.len();
                black_box(mpc.solve(&J, &s, &targets[k], &r))
            })
        });
        let stats = mpc.stats();
        eprintln!("h={horizon} {formulation:?}: {stats:?}");
    }
    group.finish();
}

fn control_tick(c: &mut Criterion) {
    let mut seed = 3;
    let J = jacobian(&mut seed);
    let clock = ManualClock::new();
    let mut cfg = PlannerConfig::default();
    cfg.control.done_threshold = 1e-12;
    let mut core = ControlCore::new(cfg, P, clock.clone(), Some(&J * 0.9)).expect("core");
    let targets = [
        &J * Vector3::new(0.01, -0.005, 0.004),
        &J * Vector3::new(-0.004, 0.006, -0.003),
    ];
    let mut r = Vector3::zeros();
    let mut k = 0u64;
    c.bench_function("control_tick_p18_h5_rtm", |b| {
        b.iter(|| {
            let obs = Observation {
                features: &J * r,
                captured_at: clock.now(),
                source: FeatureSource::FullyVisible,
            };
            // Switch targets every 10 ticks so that the arm keeps moving and the
            // estimator keeps updating, as in a real approach.
            let target = &targets[((k / 10) % 2) as usize];
            let out = core.tick(&TickInput {
                observation: Some(&obs),
                robot_position: r,
                target,
                predictor_alive: true,
            });
            r += out.command.velocity_mps * DT;
            clock.advance(Duration::from_millis(100));
            k += 1;
            black_box(out)
        })
    });
    eprintln!("control: {:?}", core.counters());
}

criterion_group! {
    name = benches;
    config = Criterion::default().sample_size(60).measurement_time(Duration::from_secs(3)).warm_up_time(Duration::from_secs(1));
    targets = estimators, mpc, control_tick
}
criterion_main!(benches);
