//! FeatureSpec: validation, serde, hash.

#![allow(clippy::unwrap_used, clippy::needless_range_loop)]

use shapeservo_shape::{BasisKind, FeatureSpec, FitError, FitMethod, ShapeKind, SpecParams};

const CENTERLINE_JSON: &str = r#"{
    "kind": "centerline", "method": "lsm", "basis": "bernstein", "order": 5, "num_points": 64
}"#;

#[test]
fn json_config_round_trips_and_matches_table3() {
    let spec: FeatureSpec = serde_json::from_str(CENTERLINE_JSON).unwrap();
    assert_eq!(spec, FeatureSpec::table3(ShapeKind::Centerline));
    let json = serde_json::to_string(&spec).unwrap();
    let back: FeatureSpec = serde_json::from_str(&json).unwrap();
    assert_eq!(back, spec);
    let contour: FeatureSpec = serde_json::from_str(
        r#"{"kind":"contour","method":"mls","basis":"trigonometric","order":4,"support_radius":0.2,
            "pca_components":1,"num_points":64}"#,
    )
    .unwrap();
    assert_eq!(contour, FeatureSpec::table3(ShapeKind::Contour));
    for kind in [ShapeKind::Centerline, ShapeKind::Contour, ShapeKind::Surface, ShapeKind::Rigid] {
        let t = FeatureSpec::table3(kind);
        // table3 specs pass the same validation as user specs.
        assert_eq!(FeatureSpec::new(t.params().clone()).unwrap(), t);
    }
}

#[test]
fn invalid_configs_are_rejected() {
    let cases = [
        // unknown field
        r#"{"kind":"centerline","method":"lsm","basis":"bernstein","order":5,"num_points":64,"colour":1}"#,
        // unknown basis
        r#"{"kind":"centerline","method":"lsm","basis":"hermite","order":5,"num_points":64}"#,
        // order 0
        r#"{"kind":"centerline","method":"lsm","basis":"bernstein","order":0,"num_points":64}"#,
        // N too small for the order
        r#"{"kind":"centerline","method":"lsm","basis":"bernstein","order":5,"num_points":7}"#,
        // MLS without d
        r#"{"kind":"contour","method":"mls","basis":"bernstein","order":4,"pca_components":1,"num_points":64}"#,
        // d ≤ 0
        r#"{"kind":"contour","method":"mls","basis":"bernstein","order":4,"support_radius":0.0,"pca_components":1,"num_points":64}"#,
        // m > N
        r#"{"kind":"contour","method":"mls","basis":"bernstein","order":4,"support_radius":0.2,"pca_components":65,"num_points":64}"#,
        // LSM with an MLS field
        r#"{"kind":"centerline","method":"lsm","basis":"bernstein","order":5,"num_points":64,"support_radius":0.2}"#,
        // surface without box
        r#"{"kind":"surface","method":"lsm","basis":"polynomial","order":2,"order_y":2,"num_points":32}"#,
        // surface without order_y
        r#"{"kind":"surface","method":"lsm","basis":"polynomial","order":2,"num_points":32,
            "normalisation":{"x_min":0,"x_max":1,"y_min":0,"y_max":1}}"#,
        // order_y on a curve
        r#"{"kind":"centerline","method":"lsm","basis":"bernstein","order":5,"order_y":2,"num_points":64}"#,
        // unknown field inside the box
        r#"{"kind":"surface","method":"lsm","basis":"polynomial","order":2,"order_y":2,"num_points":32,
            "normalisation":{"x_min":0,"x_max":1,"y_min":0,"y_max":1,"z_min":0}}"#,
        // negative ridge
        r#"{"kind":"centerline","method":"lsm","basis":"bernstein","order":5,"num_points":64,"ridge":-1}"#,
        // rigid with MLS
        r#"{"kind":"rigid","method":"mls","basis":"polynomial","order":2,"num_points":32,"support_radius":0.2,"pca_components":1}"#,
        // rigid with one anchor
        r#"{"kind":"rigid","method":"lsm","basis":"polynomial","order":0,"num_points":32}"#,
        // PCA basis of the wrong shape
        r#"{"kind":"contour","method":"mls","basis":"bernstein","order":4,"support_radius":0.2,"pca_components":1,
            "num_points":64,"pca_basis":{"rows":64,"cols":1,"values":[1.0]}}"#,
        // PCA mean of the wrong size
        r#"{"kind":"contour","method":"mls","basis":"bernstein","order":4,"support_radius":0.2,"pca_components":1,
            "num_points":64,"pca_mean":[0.0, 1.0]}"#,
        // PCA mean on an LSM spec
        r#"{"kind":"centerline","method":"lsm","basis":"bernstein","order":5,"num_points":64,"pca_mean":[0.0]}"#,
        // order above MAX_ORDER
        r#"{"kind":"centerline","method":"lsm","basis":"bernstein","order":13,"num_points":640}"#,
    ];
    for json in cases {
        assert!(serde_json::from_str::<FeatureSpec>(json).is_err(), "accepted: {json}");
    }
}

#[test]
fn validation_errors_are_typed() {
    let mut p = FeatureSpec::table3(ShapeKind::Centerline).params().clone();
    p.num_points = 7;
    assert_eq!(FeatureSpec::new(p), Err(FitError::TooFewPoints { points: 7, unknowns: 6, needed: 8 }));
    // Surface at the paper's limit: 25 unknowns on 32 points is admitted, 36 is not.
    let mut p = FeatureSpec::table3(ShapeKind::Surface).params().clone();
    p.order = 4;
    p.order_y = Some(4);
    assert!(FeatureSpec::new(p.clone()).is_ok());
    p.order = 5;
    p.order_y = Some(5);
    assert!(matches!(FeatureSpec::new(p), Err(FitError::TooFewPoints { unknowns: 36, .. })));
    // A non-orthonormal PCA basis.
    let mut p = FeatureSpec::table3(ShapeKind::Contour).params().clone();
    p.pca_basis = Some(shapeservo_shape::PcaBasis { rows: 64, cols: 1, values: vec![1.0; 64] });
    assert!(matches!(FeatureSpec::new(p), Err(FitError::InvalidSpec(_))));
    // A rigid template of the wrong size.
    let t = FeatureSpec::table3(ShapeKind::Rigid);
    assert!(matches!(t.with_rigid_template(&[nalgebra::Point3::origin(); 3]), Err(FitError::InvalidSpec(_))));
    assert!(FeatureSpec::table3(ShapeKind::Centerline).with_support_radius(0.2).is_err());
}

#[test]
fn feature_dims() {
    let dims = [
        (ShapeKind::Centerline, 18),
        (ShapeKind::Contour, 15),
        (ShapeKind::Surface, 9),
        (ShapeKind::Rigid, 9),
    ];
    for (kind, p) in dims {
        assert_eq!(FeatureSpec::table3(kind).feature_dim(), p, "{kind:?}");
    }
    let mut p = FeatureSpec::table3(ShapeKind::Contour).params().clone();
    p.pca_components = Some(3);
    assert_eq!(FeatureSpec::new(p).unwrap().feature_dim(), 45);
}

#[test]
fn spec_hash_is_stable_and_content_sensitive() {
    // Golden values: the hash is part of the wire contract, so it must never drift.
    assert_eq!(FeatureSpec::table3(ShapeKind::Centerline).spec_hash(), GOLDEN_CENTERLINE);
    assert_eq!(FeatureSpec::table3(ShapeKind::Contour).spec_hash(), GOLDEN_CONTOUR);
    let base = FeatureSpec::table3(ShapeKind::Contour);
    let p = base.params().clone();
    let variants = [
        SpecParams { basis: BasisKind::Bernstein, ..p.clone() },
        SpecParams { order: 3, ..p.clone() },
        SpecParams { support_radius: Some(0.25), ..p.clone() },
        SpecParams { pca_components: Some(2), ..p.clone() },
        SpecParams { num_points: 65, ..p.clone() },
        SpecParams { ridge: 1e-9, ..p.clone() },
        SpecParams { kind: ShapeKind::Centerline, ..p.clone() },
        SpecParams { method: FitMethod::Lsm, support_radius: None, pca_components: None, ..p.clone() },
    ];
    let mut seen = vec![base.spec_hash()];
    for v in variants {
        let h = FeatureSpec::new(v).unwrap().spec_hash();
        assert!(!seen.contains(&h));
        seen.push(h);
    }
    // -0.0 and 0.0 are the same spec.
    let a = FeatureSpec::new(SpecParams { ridge: 0.0, ..p.clone() }).unwrap();
    let b = FeatureSpec::new(SpecParams { ridge: -0.0, ..p }).unwrap();
    assert_eq!(a.spec_hash(), b.spec_hash());
}

const GOLDEN_CENTERLINE: u64 = 8_658_283_362_213_232_387;
const GOLDEN_CONTOUR: u64 = 3_255_062_044_649_545_312;
