//! Config files: valid ones parse and validate, invalid ones are rejected.

use shapeservo_planner::{EstimatorConfig, MpcConfig, PlannerConfig, PlannerError, RtmConfig};

fn parse(json: &str) -> Result<PlannerConfig, String> {
    let cfg: PlannerConfig = serde_json::from_str(json).map_err(|e| format!("parse: {e}"))?;
    cfg.validate().map_err(|e| format!("validate: {e}"))?;
    Ok(cfg)
}

#[test]
fn defaults_are_valid_and_follow_the_paper() {
    let cfg = PlannerConfig::default();
    cfg.validate().unwrap();
    assert_eq!(cfg.control.period_s, 0.1);
    assert_eq!(cfg.mpc.horizon, 5);
    assert_eq!(cfg.mpc.velocity_max_mps, [0.01; 3]);
    assert_eq!(cfg.mpc.velocity_min_mps, [-0.01; 3]);
    let EstimatorConfig::Rtm(rtm) = &cfg.estimator else {
        panic!("default estimator is RTM")
    };
    assert_eq!(rtm.window, 10);
    approx::assert_relative_eq!(rtm.weights.iter().sum::<f64>(), 1.0, epsilon = 1e-12);
}

#[test]
fn empty_and_partial_files_fill_in_defaults() {
    assert_eq!(parse("{}").unwrap(), PlannerConfig::default());
    let cfg = parse(
        r#"{
            "control": { "period_s": 0.05, "command_validity_s": 0.2 },
            "estimator": { "kind": "rtm", "window": 20, "forgetting": 0.9 },
            "mpc": { "horizon": 15,
                     "workspace": { "min_m": [0.2, -0.3, 0.05], "max_m": [0.7, 0.3, 0.5] } },
            "exploration": { "step_m": 0.004 }
        }"#,
    )
    .unwrap();
    assert_eq!(cfg.control.period_s, 0.05);
    assert_eq!(cfg.mpc.horizon, 15);
    assert!(cfg.mpc.workspace.is_some());
    let EstimatorConfig::Rtm(rtm) = cfg.estimator else {
        panic!()
    };
    assert_eq!(rtm.window, 20);
    assert_eq!(rtm.weights, RtmConfig::default().weights);
}

#[test]
fn every_estimator_kind_parses() {
    for kind in ["rtm", "broyden", "iem", "ukf"] {
        let cfg = parse(&format!(r#"{{ "estimator": {{ "kind": "{kind}" }} }}"#)).unwrap();
        let name = match cfg.estimator {
            EstimatorConfig::Rtm(_) => "rtm",
            EstimatorConfig::Broyden(_) => "broyden",
            EstimatorConfig::Iem(_) => "iem",
            EstimatorConfig::Ukf(_) => "ukf",
        };
        assert_eq!(name, kind);
    }
}

#[test]
fn config_round_trips_through_json() {
    let cfg = PlannerConfig {
        mpc: MpcConfig {
            horizon: 15,
            ..MpcConfig::default()
        },
        ..PlannerConfig::default()
    };
    let json = serde_json::to_string_pretty(&cfg).unwrap();
    assert_eq!(parse(&json).unwrap(), cfg);
}

#[test]
fn unknown_fields_are_rejected_everywhere() {
    for bad in [
        r#"{ "contol": {} }"#,
        r#"{ "control": { "period": 0.1 } }"#,
        r#"{ "mpc": { "horizon": 5, "horzion": 6 } }"#,
        r#"{ "mpc": { "workspace": { "min_m": [0,0,0], "max_m": [1,1,1], "margin": 0.1 } } }"#,
        r#"{ "estimator": { "kind": "rtm", "eta": 10 } }"#,
        r#"{ "estimator": { "kind": "ukf", "q": 1.0 } }"#,
        r#"{ "estimator": { "kind": "kalman" } }"#,
        r#"{ "exploration": { "step": 0.01 } }"#,
    ] {
        let err = parse(bad).unwrap_err();
        assert!(err.starts_with("parse"), "{bad}: {err}");
    }
}

#[test]
fn out_of_range_values_are_rejected_by_validation() {
    for bad in [
        r#"{ "control": { "period_s": 0 } }"#,
        r#"{ "control": { "period_s": -0.1 } }"#,
        r#"{ "control": { "command_validity_s": 0.05 } }"#,
        r#"{ "control": { "max_blind_s": 0 } }"#,
        r#"{ "estimator": { "kind": "rtm", "window": 0 } }"#,
        r#"{ "estimator": { "kind": "rtm", "forgetting": 1.5 } }"#,
        r#"{ "estimator": { "kind": "rtm", "weights": [0.5, 0.5, 0.5] } }"#,
        r#"{ "estimator": { "kind": "rtm", "weights": [1.0, 0.0, 0.0] } }"#,
        r#"{ "estimator": { "kind": "broyden", "gain": 0 } }"#,
        r#"{ "estimator": { "kind": "iem", "window": 3, "min_samples": 5 } }"#,
        r#"{ "estimator": { "kind": "ukf", "measurement_variance": -1 } }"#,
        r#"{ "mpc": { "horizon": 0 } }"#,
        r#"{ "mpc": { "velocity_min_mps": [0.001, -0.01, -0.01] } }"#,
        r#"{ "mpc": { "input_weight": 0 } }"#,
        r#"{ "mpc": { "workspace": { "min_m": [0, 0, 1], "max_m": [1, 1, 1] } } }"#,
        r#"{ "mpc": { "velocity_max_mps": [0.002, 0.002, 0.002] }, "exploration": {} }"#,
        r#"{ "exploration": { "step_m": 0.001, "position_tolerance_m": 0.002 } }"#,
    ] {
        let err = parse(bad).unwrap_err();
        assert!(err.starts_with("validate"), "{bad}: {err}");
    }
}

#[test]
fn validation_errors_name_the_field() {
    let mut cfg = PlannerConfig::default();
    cfg.mpc.horizon = 0;
    match cfg.validate() {
        Err(PlannerError::InvalidConfig { field, .. }) => assert_eq!(field, "mpc.horizon"),
        other => panic!("{other:?}"),
    }
}
