//! Small, fast versions of the experiments: one closed-loop run end to end, and the
//! outputs a user gets from a scenario file.
#![allow(clippy::unwrap_used, clippy::panic)]

use shapeservo_experiments::fill::{Filler, TrainingPlan, prepare};
use shapeservo_experiments::report::{Options, run_scenario};
use shapeservo_experiments::{ExperimentScenario, Fill, Method, Object, run};

fn temp_dir(name: &str) -> std::path::PathBuf {
    let dir = std::env::temp_dir().join(format!("shapeservo-exp-{name}-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// The model a run fills with does not depend on the run's seed: `--all` prepares one per
/// object for all its seeds, and a case run on its own must fill with the same one to give
/// the same result.
#[test]
fn a_runs_seed_does_not_change_the_model_it_fills_with() {
    let mut one = ExperimentScenario::paper(Object::Cable, Method::Cm3);
    one.fill = Fill::Linear;
    let three = ExperimentScenario { seed: 3, ..one.clone() };
    let plan = TrainingPlan { cache_dir: temp_dir("seeds"), epochs: 1, seconds: Some(1.0), rollout_steps: 1, arch: shapeservo_experiments::fill::DEFAULT_ARCH, progress: false };
    let sim = three.sim_scenario().unwrap();
    let input = shapeservo_experiments::fill::camera_babbling(&three, &sim, 1, 5).unwrap().remove(0).input;
    let predict = |s: &ExperimentScenario| prepare(s, &s.sim_scenario().unwrap(), &plan).unwrap().predict(&input).unwrap().unwrap();
    assert_eq!(predict(&one), predict(&three));
}

/// CM3 on the cable under the moving occluder, the hidden part filled by the linear
/// J_c model: it converges, the metrics agree with the trace, and the fill was used.
#[test]
fn cm3_servoes_the_cable_to_its_target_under_the_occluder() {
    let mut s = ExperimentScenario::paper(Object::Cable, Method::Cm3);
    s.fill = Fill::Linear;
    s.max_ticks = 200;
    let sim = s.sim_scenario().unwrap();
    let plan = TrainingPlan { cache_dir: temp_dir("models"), epochs: 1, seconds: Some(1.0), rollout_steps: 1, arch: shapeservo_experiments::fill::DEFAULT_ARCH, progress: false };
    let filler = prepare(&s, &sim, &plan).unwrap();
    assert!(matches!(filler, Filler::Linear(_)));
    let r = run(&s, &filler, None).unwrap();
    let m = &r.metrics;
    assert!(m.converged, "{m:?}");
    assert!(m.final_error < 2.0 * m.threshold, "final error {} against threshold {}", m.final_error, m.threshold);
    assert_eq!(m.t_max as usize, r.trace.len());
    assert!(m.t_d.is_some() && m.t_s.is_some());
    assert!(m.occluded_ticks > 0, "the occluder never covered the cable");
    assert_eq!(m.workspace_violations, 0, "CM3 holds its workspace rows");
    assert!(m.max_speed_mps <= 0.01 + 1e-9, "saturation: {}", m.max_speed_mps);
    // The demonstration moved the gripper by the default offset.
    let offset = Object::Cable.default_target_offset_m();
    for i in 0..3 {
        assert!((r.r_target_m[i] - r.r_start_m[i] - offset[i]).abs() < 1e-3);
    }
    let snapshot = r.occlusion_snapshot.as_ref().expect("a frame filled from the prediction");
    assert!(snapshot.visible.iter().any(|v| !v));
    // The camera edge sees the cable within a few millimetres of the truth.
    assert!(r.observation_error_m.unwrap() < 0.01, "{:?}", r.observation_error_m);
    // Occlusion compensation is measured on the occluded ticks.
    let filled = r.trace.iter().filter(|t| t.occluded && t.fill_error_m.is_some()).count();
    assert!(filled > 0, "no occluded tick had its fill measured");
    let fill = m.fill_error_mean_m.expect("a fill error");
    assert!(fill.is_finite() && fill > 0.0, "fill error {fill}");
    assert!(m.occluded_error_gap.is_some_and(f64::is_finite), "{:?}", m.occluded_error_gap);
    println!(
        "CM3 cable: T_max {} t_d {:?} t_s {:?} d_eff {:.1} mm, error {:.3e} -> {:.3e}, {} occluded ticks, fill error {:.2} mm, gap {:?}, exit jump {:?}",
        m.t_max,
        m.t_d,
        m.t_s,
        m.d_eff_m * 1e3,
        m.initial_error,
        m.final_error,
        m.occluded_ticks,
        fill * 1e3,
        m.occluded_error_gap,
        m.exit_jump
    );
}

/// An experiment's commands pass through the robot edge's governor, as on the robot: a
/// controller allowed three times the paper's saturation asks for more than 1 cm/s, and
/// the arm never gets more than 1 cm/s on any axis, nor moves more than 1 mm per tick.
#[test]
fn commands_beyond_the_saturation_are_clamped_by_the_governor() {
    let mut s = ExperimentScenario::paper(Object::Cable, Method::Cm3);
    s.fill = Fill::Hold;
    s.occluder = None;
    s.controller_saturation_mps = Some(0.03);
    s.max_ticks = 30;
    let r = run(&s, &Filler::Hold, None).unwrap();
    let m = &r.metrics;
    assert!(m.max_speed_mps > 0.011, "the controller never asked for more than the saturation: {}", m.max_speed_mps);
    assert!(m.max_applied_speed_mps <= 0.01 + 1e-12, "the governor let {} m/s through", m.max_applied_speed_mps);
    assert!(m.governed_ticks > 0);
    for w in r.trace.windows(2) {
        for i in 0..3 {
            let step = (w[1].r[i] - w[0].r[i]).abs();
            assert!(step <= 0.01 * 0.1 + 1e-9, "tick {}: the gripper moved {step} m on axis {i}", w[1].tick);
        }
    }
}

/// A scenario file run as a user would: the folder holds the run log, the metrics and
/// the plot, and the run log has one record per tick.
#[test]
fn a_scenario_run_writes_its_log_metrics_and_plot() {
    let out = temp_dir("run");
    let file = out.join("scenario.json");
    std::fs::write(
        &file,
        r#"{"name": "small", "object": "cable", "method": "cm4", "fill": "hold", "max_ticks": 40,
            "occluder": {"start_tick": 2, "end_tick": 10}}"#,
    )
    .unwrap();
    let scenario = ExperimentScenario::from_file(&file).unwrap();
    let options = Options { out_dir: out.clone(), models_dir: out.join("models"), train_epochs: 1, train_seconds: Some(1.0), ..Options::default() };
    let r = run_scenario(&scenario, &options).unwrap();
    let dir = out.join("small");
    for name in ["planner.jsonl", "metrics.json", "result.json", "fig64.png"] {
        assert!(dir.join(name).metadata().unwrap().len() > 0, "{name} is missing or empty");
    }
    let log = std::fs::read_to_string(dir.join("planner.jsonl")).unwrap();
    assert_eq!(log.lines().count() as u64, r.exploration_ticks + r.metrics.t_max);
    let metrics: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(dir.join("metrics.json")).unwrap()).unwrap();
    assert_eq!(metrics["t_max"], r.metrics.t_max);
    let png = std::fs::read(dir.join("fig64.png")).unwrap();
    assert_eq!(&png[1..4], b"PNG");
    std::fs::remove_dir_all(&out).ok();
}

#[test]
fn a_bad_scenario_file_is_refused_before_anything_runs() {
    let out = temp_dir("bad");
    let file = out.join("bad.json");
    std::fs::write(&file, r#"{"name": "x", "object": "cable", "method": "cm5"}"#).unwrap();
    let err = format!("{:#}", ExperimentScenario::from_file(&file).unwrap_err());
    assert!(err.contains("cm5") && err.contains("bad.json"), "{err}");
    std::fs::remove_dir_all(&out).ok();
}

#[test]
fn every_shipped_scenario_file_parses() {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("scenarios");
    let mut count = 0;
    for entry in std::fs::read_dir(&dir).unwrap() {
        let path = entry.unwrap().path();
        if path.extension().is_some_and(|e| e == "json") {
            let s = ExperimentScenario::from_file(&path).unwrap();
            assert_eq!(path.file_stem().unwrap().to_str().unwrap(), s.name, "{} names itself {}", path.display(), s.name);
            s.sim_scenario().unwrap();
            count += 1;
        }
    }
    assert_eq!(count, 17);
}

/// The sheet's features, fitted in its own frame at fixed sites, are still under the
/// camera's noise and follow a locally fitted Ĵ over 1 mm steps (§III's surface model;
/// sampled along image rows they were neither: 26 % of the task and a correlation of −0.12).
#[test]
fn the_sheet_features_are_still_under_noise_and_follow_j_over_one_millimetre_steps() {
    use shapeservo_experiments::features::{StudyConfig, stability};
    let s = stability(Object::Sheet, 1, &StudyConfig { static_frames: 12, steps: 40, ..StudyConfig::default() }).unwrap();
    assert!(s.static_fraction <= 0.01, "still noise is {:.2} % of the task", 100.0 * s.static_fraction);
    assert!(s.step_correlation >= 0.9, "corr(Δs, Ĵu) = {:.3}", s.step_correlation);
    // The same study on the sim's true points: the features themselves are smooth.
    let truth = stability(Object::Sheet, 1, &StudyConfig { static_frames: 2, steps: 40, truth: true, ..StudyConfig::default() }).unwrap();
    assert!(truth.step_correlation >= 0.99, "{truth:?}");
}

/// The camera's noise floor under the rollout table: the twin extraction leaves the walk
/// as it was, and two noise draws of one state are apart by a fraction of a millimetre,
/// not zero (a twin under the same noise would give 0).
#[test]
fn the_noise_floor_comes_from_a_second_noise_draw_of_the_same_states() {
    use shapeservo_experiments::fill::{camera_babbling, camera_babbling_and_floor};
    let s = ExperimentScenario::paper(Object::Cable, Method::Cm3);
    let sim = s.sim_scenario().unwrap();
    let plain = camera_babbling(&s, &sim, 20, 99).unwrap();
    let (walked, floor_m, states) = camera_babbling_and_floor(&s, &sim, 20, 99).unwrap();
    assert_eq!(plain.len(), walked.len());
    assert!(plain.iter().zip(&walked).all(|(a, b)| a.c_next == b.c_next && a.input.u_k == b.input.u_k));
    assert!(states >= 20, "{states}");
    println!("cable: noise floor {:.3} mm over {states} states", floor_m * 1e3);
    assert!(floor_m > 1e-4 && floor_m < 2e-3, "{floor_m} m");
}

/// The predictors' babbling covers the task's workspace box: it stays inside it (to within
/// how far the sim's gripper follows a step) and reaches across most of it on every axis,
/// towards the demonstrated target where the servo run goes, not only around the start.
#[test]
fn the_babbling_covers_the_task_box() {
    use shapeservo_experiments::fill::{babbling_box, camera_babbling};
    let s = ExperimentScenario::paper(Object::Cable, Method::Cm3);
    let sim = s.sim_scenario().unwrap();
    let start = shapeservo_sim::World::new(&sim).unwrap().gripper_position().coords;
    let (low, high) = babbling_box(&s, start);
    let walk = camera_babbling(&s, &sim, shapeservo_experiments::fill::TRAINING_SAMPLES, 7).unwrap();
    let r: Vec<nalgebra::Vector3<f64>> = walk.iter().map(|t| nalgebra::Vector3::from(t.input.r_k)).collect();
    for axis in 0..3 {
        let (min, max) = r.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), p| (a.min(p[axis]), b.max(p[axis])));
        println!("axis {axis}: box {:.3}..{:.3} m, walked {min:.3}..{max:.3} m", low[axis], high[axis]);
        assert!(min >= low[axis] - 1e-3 && max <= high[axis] + 1e-3, "axis {axis}: walked {min:.3}..{max:.3}, box {:.3}..{:.3}", low[axis], high[axis]);
        assert!(max - min >= 0.7 * (high[axis] - low[axis]), "axis {axis}: walked {min:.3}..{max:.3} of the box {:.3}..{:.3}", low[axis], high[axis]);
    }
}
