//! Per-tick costs of the robot edge: the governor, a whole node tick on the
//! kinematic driver, and RTDE package encoding/decoding.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic, missing_docs)]

use std::hint::black_box;

use criterion::{Criterion, criterion_group, criterion_main};
use nalgebra::Vector3;
use shapeservo_edge_robot::rtde::client::{OUTPUT_NAMES, OUTPUT_TYPES};
use shapeservo_edge_robot::rtde::wire::{self, FieldValue, PackageBuffer, Recipe};
use shapeservo_edge_robot::{
    KinematicDriver, RobotEdge, SafetyConfig, SafetyGovernor, VelocityCommand, WorkspaceBox,
};

fn safety() -> SafetyConfig {
    SafetyConfig::paper_defaults(WorkspaceBox { min_m: [-0.1; 3], max_m: [0.1; 3] })
}

fn command(k: u64, now: f64) -> VelocityCommand {
    let phase = k as f64 * 0.37;
    VelocityCommand {
        seq: k,
        sender: "planner".into(),
        velocity_mps: vec![0.02 * phase.sin(), 0.02 * phase.cos(), 0.005],
        valid_until_s: now + 0.5,
    }
}

fn bench_governor(c: &mut Criterion) {
    let mut g = SafetyGovernor::new(safety()).unwrap();
    let mut k = 0u64;
    let r = Vector3::new(0.05, -0.02, 0.09);
    c.bench_function("governor_offer_and_step", |b| {
        b.iter(|| {
            k += 1;
            let now = k as f64 * 0.1;
            let _ = g.offer(now, black_box(&command(k, now)));
            black_box(g.step(now, black_box(&r)))
        })
    });
}

fn bench_node_tick(c: &mut Criterion) {
    let mut node = RobotEdge::new(KinematicDriver::new(Vector3::zeros()).unwrap(), safety()).unwrap();
    let mut k = 0u64;
    c.bench_function("robot_edge_tick_kinematic", |b| {
        b.iter(|| {
            k += 1;
            let now = k as f64 * 0.1;
            black_box(node.tick(now, Some(&command(k, now))))
        })
    });
}

fn bench_rtde(c: &mut Criterion) {
    let recipe = Recipe {
        id: 1,
        names: OUTPUT_NAMES.iter().map(|s| s.to_string()).collect(),
        types: OUTPUT_TYPES.to_vec(),
    };
    let values = [
        FieldValue::Double(12.5),
        FieldValue::Vector6d([-0.4, 0.1, 0.3, 0.0, 3.1, 0.0]),
        FieldValue::Int32(7),
        FieldValue::Int32(1),
        FieldValue::Uint32(2),
    ];
    let payload = recipe.encode_data(&values).unwrap();
    let package = wire::encode_package(wire::DATA_PACKAGE, &payload).unwrap();
    c.bench_function("rtde_encode_output_package", |b| {
        b.iter(|| wire::encode_package(wire::DATA_PACKAGE, &recipe.encode_data(black_box(&values)).unwrap()))
    });
    // 50 packages: what a 500 Hz e-Series stream delivers per 10 Hz tick.
    let burst: Vec<u8> = std::iter::repeat_n(package.iter().copied(), 50).flatten().collect();
    c.bench_function("rtde_decode_50_package_burst", |b| {
        b.iter(|| {
            let mut buffer = PackageBuffer::new();
            buffer.push(black_box(&burst));
            let mut n = 0;
            while let Some(p) = buffer.next_package().unwrap() {
                black_box(recipe.decode_data(&p.payload).unwrap());
                n += 1;
            }
            assert_eq!(n, 50);
        })
    });
}

criterion_group!(benches, bench_governor, bench_node_tick, bench_rtde);
criterion_main!(benches);
