//! Criterion benches of the goals in README.md: one quasi-static step of the
//! 64-node cable and of the 32×32 sheet, and one 640×480 RGB + depth render.
//! Each is measured twice: `wall/…` in wall time and `cpu/…` in the CPU time
//! of the benchmarking thread (see cpu_clock.rs).

#![allow(clippy::panic)]

use std::hint::black_box;

mod cpu_clock;

use criterion::measurement::Measurement;
use criterion::{Criterion, criterion_group, criterion_main};
use cpu_clock::ThreadCpu;
use nalgebra::Vector3;
use shapeservo_sim::{Camera, ObjectKind, Scenario, World};

/// A slow back-and-forth circle inside the workspace at the paper's speed
/// limit (|u_i| ≤ 0.01 m/s, 10 Hz), so every step moves the gripper 1–1.4 mm.
fn velocity(k: u64) -> Vector3<f64> {
    let phase = (k % 200) as f64 / 200.0 * std::f64::consts::TAU;
    Vector3::new(0.01 * phase.cos(), 0.01 * phase.sin(), 0.01 * (2.0 * phase).sin())
}

fn bench_step<M: Measurement + 'static>(c: &mut Criterion<M>, kind: ObjectKind, name: &str) {
    let scenario = Scenario::default_for(kind);
    let mut world = match World::new(&scenario) {
        Ok(w) => w,
        Err(e) => panic!("world: {e}"),
    };
    let mut k = 0u64;
    c.bench_function(name, |b| {
        b.iter(|| {
            k += 1;
            match world.step(velocity(k), 0.1) {
                Ok(report) => black_box(report),
                Err(e) => panic!("step {k}: {e}"),
            }
        })
    });
}

fn steps<M: Measurement + 'static>(c: &mut Criterion<M>, clock: &str) {
    bench_step(c, ObjectKind::Cable, &format!("{clock}/step_cable_64_nodes"));
    bench_step(c, ObjectKind::Loop, &format!("{clock}/step_loop_64_nodes"));
    bench_step(c, ObjectKind::Sheet, &format!("{clock}/step_sheet_32x32_nodes"));
}

fn render<M: Measurement + 'static>(c: &mut Criterion<M>, clock: &str) {
    for kind in [ObjectKind::Cable, ObjectKind::Sheet] {
        let scenario = Scenario::default_for(kind);
        let mut world = match World::new(&scenario) {
            Ok(w) => w,
            Err(e) => panic!("world: {e}"),
        };
        // Put the scheduled occluder in view (t = 10 s is mid-sweep).
        if let Err(e) = world.set_time(10.0) {
            panic!("{e}");
        }
        let camera = match Camera::new(&scenario) {
            Ok(c) => c,
            Err(e) => panic!("camera: {e}"),
        };
        let occluder = world.occluder_state().clone();
        c.bench_function(&format!("{clock}/render_640x480_rgbd_{}", kind.name()), |b| {
            b.iter(|| match camera.render(&world, &occluder) {
                Ok(frame) => black_box(frame),
                Err(e) => panic!("render: {e}"),
            })
        });
    }
}

fn wall(c: &mut Criterion) {
    steps(c, "wall");
    render(c, "wall");
}

fn cpu(c: &mut Criterion<ThreadCpu>) {
    steps(c, "cpu");
    render(c, "cpu");
}

criterion_group!(wall_clock, wall);
criterion_group! {
    name = cpu_clock_group;
    config = Criterion::default().with_measurement(ThreadCpu);
    targets = cpu
}
criterion_main!(cpu_clock_group, wall_clock);
