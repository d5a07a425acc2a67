//! `shapeservo demo` end to end: router, robot edge (sim), camera edge (remote-sim) and
//! planner over Zenoh on loopback, servoing the cable through the scripted occlusion.
#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use std::time::Duration;

use shapeservo_deploy::stack::{StackConfig, run};

#[tokio::test(flavor = "multi_thread", worker_threads = 4)]
async fn the_distributed_demo_converges_through_the_occlusion() {
    let out = std::env::temp_dir().join(format!("shapeservo-demo-{}", std::process::id()));
    // Twice the paper's rate, to keep the test short; the motion per second is the same.
    let config = StackConfig { out_dir: out.clone(), rate_hz: 20.0, max_ticks: 1200, ..StackConfig::default() };
    let mut lines = 0;
    let summary = tokio::time::timeout(Duration::from_secs(120), run(&config, |_| lines += 1))
        .await
        .expect("the demo finishes within 120 s")
        .expect("the demo runs");
    let mut shown = summary.clone();
    shown.trace.clear();
    println!("{shown:#?}");
    assert!(summary.converged, "did not converge: {summary:?}");
    assert!(summary.final_error <= summary.threshold);
    assert!(summary.final_error < 0.1 * summary.initial_error);
    assert!(summary.occluded_ticks > 0, "the scripted occlusion was never seen");
    assert!(summary.exploration_ticks > 0 && summary.t_d_ticks.is_some() && summary.t_s_ticks.is_some());
    assert!(summary.d_eff_m > 0.03, "the arm barely moved: {} m", summary.d_eff_m);
    assert_eq!(lines as u64, summary.t_max_ticks);
    let log = std::fs::read_to_string(&summary.run_log).unwrap();
    assert!(log.lines().count() as u64 >= summary.t_max_ticks, "the run log misses ticks");
    assert!(summary.plot.as_ref().is_some_and(|p| p.exists()), "no plot");
    assert!(out.join("summary.json").exists());
    let _ = std::fs::remove_dir_all(&out);
}
