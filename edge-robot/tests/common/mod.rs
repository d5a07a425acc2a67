//! Helpers shared by the integration tests.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]
#![allow(dead_code)]

use std::sync::mpsc;
use std::time::Duration;

use shapeservo_edge_robot::{SafetyConfig, VelocityCommand, WorkspaceBox};

/// Runs `body` on its own thread and fails the test if it does not finish
/// within `limit`, so that no test can hang the suite.
pub fn with_timeout<F>(limit: Duration, body: F)
where
    F: FnOnce() + Send + 'static,
{
    let (tx, rx) = mpsc::channel();
    let handle = std::thread::spawn(move || {
        body();
        let _ = tx.send(());
    });
    match rx.recv_timeout(limit) {
        Ok(()) => handle.join().expect("test body panicked"),
        Err(mpsc::RecvTimeoutError::Disconnected) => {
            // The body panicked before sending; surface its panic.
            if let Err(panic) = handle.join() {
                std::panic::resume_unwind(panic);
            }
        }
        Err(mpsc::RecvTimeoutError::Timeout) => panic!("test exceeded its {limit:?} time limit"),
    }
}

/// A 0.2 m box around the origin with the paper's 0.01 m/s saturation, a
/// 0.1 m/s² acceleration limit, 10 Hz ticks and a 0.5 s watchdog.
pub fn paper_safety() -> SafetyConfig {
    SafetyConfig::paper_defaults(WorkspaceBox { min_m: [-0.1; 3], max_m: [0.1; 3] })
}

/// Limits for driving the emulated UR at 0.05 m/s: a box around the test server's start
/// pose, 50 Hz ticks, a 0.2 s watchdog.
pub fn emulated_ur_safety() -> SafetyConfig {
    SafetyConfig {
        max_speed_mps: [0.05; 3],
        max_accel_mps2: 5.0,
        workspace: WorkspaceBox { min_m: [-0.6, -0.3, 0.0], max_m: [-0.2, 0.3, 0.5] },
        watchdog_period_s: 0.2,
        tick_period_s: 0.02,
        latency_budget_s: 0.0,
        allowed_sender: None,
    }
}

/// A command from the planner.
pub fn cmd(seq: u64, v: [f64; 3], valid_until_s: f64) -> VelocityCommand {
    VelocityCommand { seq, sender: "planner".into(), velocity_mps: v.to_vec(), valid_until_s }
}
