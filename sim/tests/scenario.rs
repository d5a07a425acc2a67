//! Scenario JSON: defaults validate and round-trip; unknown fields and
//! non-physical values are rejected with the field named.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use shapeservo_sim::{ObjectKind, ObjectParams, Scenario, SimError, World};

#[test]
fn defaults_validate_and_round_trip_through_json() {
    for kind in ObjectKind::ALL {
        let s = Scenario::default_for(kind);
        assert_eq!(s.kind(), kind);
        s.validate().unwrap_or_else(|e| panic!("{kind:?}: {e}"));
        let json = s.to_json_string().unwrap();
        let back = Scenario::from_json_str(&json).unwrap();
        assert_eq!(back, s);
    }
}

#[test]
fn unknown_field_is_rejected_with_its_name() {
    let mut v: serde_json::Value =
        serde_json::from_str(&Scenario::default_for(ObjectKind::Cable).to_json_string().unwrap()).unwrap();
    v["object"]["cable"]["stifness"] = serde_json::json!(3.0);
    let err = Scenario::from_json_str(&v.to_string()).unwrap_err();
    assert!(matches!(err, SimError::ScenarioJson(_)), "{err}");
    assert!(err.to_string().contains("stifness"), "{err}");

    let mut v: serde_json::Value =
        serde_json::from_str(&Scenario::default_for(ObjectKind::Sheet).to_json_string().unwrap()).unwrap();
    v["gripper"]["speed"] = serde_json::json!(1.0);
    let err = Scenario::from_json_str(&v.to_string()).unwrap_err();
    assert!(err.to_string().contains("speed"), "{err}");
}

fn expect_invalid(s: &Scenario, field: &str) {
    match s.validate() {
        Err(SimError::InvalidScenario { field: f, reason }) => {
            assert_eq!(f, field, "reason: {reason}");
            assert!(!reason.is_empty());
        }
        other => panic!("expected invalid `{field}`, got {other:?}"),
    }
    // World::new validates too.
    assert!(World::new(s).is_err());
}

#[test]
fn non_physical_values_are_rejected() {
    let mut s = Scenario::default_for(ObjectKind::Cable);
    if let ObjectParams::Cable(c) = &mut s.object {
        c.bending_stiffness_nm2 = -1.0;
    }
    expect_invalid(&s, "object.cable.bending_stiffness_nm2");

    let mut s = Scenario::default_for(ObjectKind::Cable);
    if let ObjectParams::Cable(c) = &mut s.object {
        c.nodes = 0;
    }
    expect_invalid(&s, "object.cable.nodes");

    let mut s = Scenario::default_for(ObjectKind::Cable);
    if let ObjectParams::Cable(c) = &mut s.object {
        c.length_m = f64::NAN;
    }
    expect_invalid(&s, "object.cable.length_m");

    let mut s = Scenario::default_for(ObjectKind::Loop);
    if let ObjectParams::Loop(l) = &mut s.object {
        l.nodes = 33;
    }
    expect_invalid(&s, "object.loop.nodes");

    let mut s = Scenario::default_for(ObjectKind::Sheet);
    if let ObjectParams::Sheet(p) = &mut s.object {
        p.membrane_stiffness_npm = 0.0;
    }
    expect_invalid(&s, "object.sheet.membrane_stiffness_npm");

    let mut s = Scenario::default_for(ObjectKind::Plate);
    s.gripper.initial_position_m[2] = 10.0;
    expect_invalid(&s, "gripper.initial_position_m");

    let mut s = Scenario::default_for(ObjectKind::Cable);
    s.camera.intrinsics.fx = -390.0;
    expect_invalid(&s, "camera.intrinsics.fx");

    let mut s = Scenario::default_for(ObjectKind::Cable);
    s.gravity_mps2 = -9.81;
    expect_invalid(&s, "gravity_mps2");
}

#[test]
fn negative_stiffness_in_json_is_a_clear_error() {
    let json = Scenario::default_for(ObjectKind::Cable)
        .to_json_string()
        .unwrap()
        .replace("\"stretch_stiffness_n\": 200.0", "\"stretch_stiffness_n\": -200.0");
    let err = Scenario::from_json_str(&json).unwrap_err();
    let msg = err.to_string();
    assert!(msg.contains("object.cable.stretch_stiffness_n") && msg.contains("-200"), "{msg}");
}
