//! CPU time per extraction, read from the kernel's per-thread scheduler
//! statistics, so the number holds on a machine shared with other jobs
//! (criterion's wall-clock numbers do not). Linux only.
//!
//! `cargo run --release -p shapeservo-edge-camera --example extraction_cpu`

#[path = "../tests/common/mod.rs"]
mod common;

use anyhow::{Context, Result};
use common::*;
use shapeservo_edge_camera::{ExtractionConfig, Extractor, RgbdFrame, ShapeSpec};

/// Nanoseconds this thread has run on a CPU.
fn thread_cpu_ns() -> Result<u64> {
    let text = std::fs::read_to_string("/proc/thread-self/schedstat").context("reading schedstat")?;
    text.split_whitespace().next().context("empty schedstat")?.parse().context("parsing schedstat")
}

fn measure(name: &str, shape: ShapeSpec, frame: &RgbdFrame, iterations: u32) -> Result<()> {
    let mut ex = Extractor::new(ExtractionConfig { shape, ..ExtractionConfig::default() })?;
    for _ in 0..20 {
        ex.extract(frame)?;
    }
    let cpu0 = thread_cpu_ns()?;
    let wall0 = std::time::Instant::now();
    for _ in 0..iterations {
        std::hint::black_box(ex.extract(std::hint::black_box(frame))?);
    }
    let cpu = (thread_cpu_ns()? - cpu0) as f64 / f64::from(iterations) / 1e6;
    let wall = wall0.elapsed().as_secs_f64() / f64::from(iterations) * 1e3;
    println!("{name:<28} cpu {cpu:>6.3} ms/frame   wall {wall:>6.3} ms/frame");
    Ok(())
}

fn main() -> Result<()> {
    let cable = cable_scene().frame(0);
    let mut occluded = cable_scene();
    occluded.rect(280, 100, 350, 400, BROWN, 0.6);
    let occluded = occluded.frame(1);
    let mut ring = Scene::new();
    ring.ring((320.0, 240.0), 70.0, 100.0, RED, object_depth);
    ring.disc((320.0, 132.0), 8.0, GREEN, 0.78);
    let ring = ring.frame(0);
    let pinched = pinched_ring_scene().frame(0);
    let mut sheet = Scene::new();
    sheet.quad([(200.0, 150.0), (460.0, 160.0), (450.0, 350.0), (210.0, 340.0)], RED, object_depth);
    let sheet = sheet.frame(0);
    let n = 300;
    println!("640x480 frames, {n} extractions each, one thread");
    measure("centerline N=64", ShapeSpec::Centerline { num_points: 64 }, &cable, n)?;
    measure("centerline N=64, occluded", ShapeSpec::Centerline { num_points: 64 }, &occluded, n)?;
    measure("contour N=64", ShapeSpec::Contour { num_points: 64 }, &ring, n)?;
    measure("contour N=64, pinched", ShapeSpec::Contour { num_points: 64 }, &pinched, n)?;
    measure("surface 4x8", ShapeSpec::Surface { rows: 4, cols: 8 }, &sheet, n)?;
    Ok(())
}
