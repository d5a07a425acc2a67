//! Steps the default sheet 400 times along the benches' slow circle and prints the time per
//! step, the solver iterations and the factorisations, to tune the solver settings:
//!
//! ```text
//! cargo run --release -p shapeservo-sim --example sheet_profile [REFACTOR_AFTER] [LBFGS_MEMORY]
//! ```
use std::time::{Duration, Instant};

use nalgebra::Vector3;
use shapeservo_sim::{ObjectKind, Scenario, World};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut scenario = Scenario::default_for(ObjectKind::Sheet);
    let arg = |k: usize, what: &str| -> Result<Option<usize>, String> {
        std::env::args().nth(k).map(|a| a.parse::<usize>().map_err(|e| format!("{what} {a:?}: {e}"))).transpose()
    };
    if let Some(v) = arg(1, "REFACTOR_AFTER")? {
        scenario.solver.refactor_after_iterations = v;
    }
    if let Some(v) = arg(2, "LBFGS_MEMORY")? {
        scenario.solver.lbfgs_memory = v;
    }
    let mut world = World::new(&scenario)?;
    let steps = 400u64;
    let (mut iterations, mut factorizations, mut refactoring) = (0, 0, Duration::ZERO);
    let start = Instant::now();
    for k in 1..=steps {
        let phase = (k % 200) as f64 / 200.0 * std::f64::consts::TAU;
        let u = Vector3::new(0.01 * phase.cos(), 0.01 * phase.sin(), 0.01 * (2.0 * phase).sin());
        let t = Instant::now();
        let report = world.step(u, 0.1).map_err(|e| format!("step {k}: {e}"))?;
        if report.factorizations > 0 {
            refactoring += t.elapsed();
        }
        iterations += report.iterations;
        factorizations += report.factorizations;
    }
    let per_step = |d: Duration| d.as_secs_f64() * 1e3 / steps as f64;
    println!(
        "refactor after {} iterations, {} L-BFGS pairs: {:.2} ms/step, {:.2} iterations/step, {:.3} factorisations/step; \
         steps that refactored: {:.2} ms/step amortised",
        scenario.solver.refactor_after_iterations,
        scenario.solver.lbfgs_memory,
        per_step(start.elapsed()),
        iterations as f64 / steps as f64,
        factorizations as f64 / steps as f64,
        per_step(refactoring),
    );
    Ok(())
}
