//! Per-solve latency percentiles of the MPC for both formulations (p = 18,
//! workspace active, 2000 solves each, targets varying every solve).
//!
//! `cargo run --release -p shapeservo-planner --example mpc_latency`
#![allow(non_snake_case)]

use std::time::Instant;

use nalgebra::{DVector, Vector3};
use shapeservo_planner::config::WorkspaceBounds;
use shapeservo_planner::{Jacobian, Mpc, MpcConfig, MpcFormulation, PlannerError};

fn main() -> Result<(), PlannerError> {
    let p = 18;
    let J = Jacobian::from_fn(p, |i, j| {
        ((i * 7 + j * 3) as f64).sin() + if i % 3 == j { 1.0 } else { 0.0 }
    });
    let s = DVector::from_fn(p, |i, _| (i as f64 * 0.3).sin() * 0.05);
    let ws = WorkspaceBounds {
        min_m: [-0.01; 3],
        max_m: [0.01; 3],
    };
    let r = Vector3::new(0.004, -0.002, 0.0);
    for formulation in [MpcFormulation::Banded, MpcFormulation::Condensed] {
        for horizon in [5, 15] {
            let cfg = MpcConfig {
                horizon,
                formulation,
                workspace: Some(ws.clone()),
                ..MpcConfig::default()
            };
            let mut mpc = Mpc::new(cfg, p, 0.1)?;
            let mut iterations = 0u64;
            let mut times_us = Vec::with_capacity(2000);
            for k in 0..2000 {
                let target = DVector::from_fn(p, |i, _| ((i + k) as f64 * 0.7).cos() * 0.05);
                let started = Instant::now();
                let out = mpc.solve(&J, &s, &target, &r)?;
                times_us.push(started.elapsed().as_secs_f64() * 1e6);
                iterations += u64::from(out.iterations);
            }
            times_us.sort_by(f64::total_cmp);
            println!(
                "{formulation:?} h={horizon}: p50 {:.0} µs, p90 {:.0} µs, p99 {:.0} µs, mean {:.1} iterations, {:?}",
                times_us[1000],
                times_us[1800],
                times_us[1980],
                iterations as f64 / 2000.0,
                mpc.stats()
            );
        }
    }
    Ok(())
}
