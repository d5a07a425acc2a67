#![allow(clippy::unwrap_used, clippy::panic)]
use shapeservo_edge_camera::{CameraError, ExtractionConfig, Extractor, HsvRange, ShapeSpec};

#[test]
fn default_config_is_valid_and_round_trips() {
    let c = ExtractionConfig::default();
    c.validate().unwrap();
    let json = serde_json::to_string(&c).unwrap();
    assert_eq!(ExtractionConfig::from_json(&json).unwrap(), c);
}

#[test]
fn partial_config_takes_defaults() {
    let c = ExtractionConfig::from_json(
        r#"{ "shape": { "surface": { "rows": 4, "cols": 8 } },
             "object": { "h_min": 100, "h_max": 130, "s_min": 80, "s_max": 255, "v_min": 40, "v_max": 255 },
             "marker": null }"#,
    )
    .unwrap();
    assert_eq!(c.shape.num_points(), 32);
    assert!(c.marker.is_none());
    assert_eq!(c.open_radius_px, ExtractionConfig::default().open_radius_px);
}

#[test]
fn unknown_fields_are_rejected() {
    for text in [
        r#"{ "shap": { "centerline": { "num_points": 64 } } }"#,
        r#"{ "shape": { "centerline": { "num_points": 64, "order": 3 } } }"#,
        r#"{ "shape": { "spline": { "num_points": 64 } } }"#,
        r#"{ "occluder": { "hsv": null, "colour": 3 } }"#,
        r#"{ "object": { "h_min": 1, "h_max": 2, "s_min": 0, "s_max": 9, "v_min": 0, "v_max": 9, "a": 1 } }"#,
    ] {
        assert!(matches!(ExtractionConfig::from_json(text), Err(CameraError::InvalidConfig { field: "json", .. })), "{text}");
    }
}

#[test]
fn out_of_range_values_are_rejected() {
    let base = ExtractionConfig::default();
    let cases = [
        ExtractionConfig { shape: ShapeSpec::Centerline { num_points: 1 }, ..base.clone() },
        ExtractionConfig { shape: ShapeSpec::Contour { num_points: 2 }, ..base.clone() },
        ExtractionConfig { shape: ShapeSpec::Surface { rows: 1, cols: 8 }, ..base.clone() },
        ExtractionConfig { object: HsvRange { h_min: 200, ..base.object }, ..base.clone() },
        ExtractionConfig { object: HsvRange { s_min: 200, s_max: 100, ..base.object }, ..base.clone() },
        ExtractionConfig { max_gap_px: f64::NAN, ..base.clone() },
        ExtractionConfig { min_depth_m: 2.0, max_depth_m: 1.0, ..base.clone() },
        ExtractionConfig { depth_window_radius_px: 5, depth_window_max_radius_px: 2, ..base.clone() },
        ExtractionConfig { min_visible_fraction: -0.1, ..base.clone() },
        ExtractionConfig { min_object_px: 0, ..base.clone() },
        ExtractionConfig { open_radius_px: 40, ..base.clone() },
    ];
    for c in cases {
        assert!(matches!(c.validate(), Err(CameraError::InvalidConfig { .. })), "{c:?}");
        assert!(Extractor::new(c).is_err());
    }
    let mut c = base.clone();
    c.occluder.min_depth_step_m = Some(0.0);
    assert!(c.validate().is_err());
}

#[test]
fn hsv_matches_opencv_convention() {
    use shapeservo_edge_camera::mask::rgb_to_hsv;
    assert_eq!(rgb_to_hsv(255, 0, 0), (0, 255, 255));
    assert_eq!(rgb_to_hsv(0, 255, 0), (60, 255, 255));
    assert_eq!(rgb_to_hsv(0, 0, 255), (120, 255, 255));
    assert_eq!(rgb_to_hsv(128, 128, 128), (0, 0, 128));
    let red = HsvRange { h_min: 170, h_max: 5, s_min: 100, s_max: 255, v_min: 50, v_max: 255 };
    assert!(red.contains_rgb(200, 30, 30));
    assert!(red.contains_rgb(200, 20, 40)); // hue just below 180 wraps
    assert!(!red.contains_rgb(30, 200, 30));
    assert!(!red.contains_rgb(90, 95, 110));
}

#[test]
fn fast_hsv_agrees_with_the_float_formula() {
    use shapeservo_edge_camera::mask::rgb_to_hsv;
    let mut worst = (0i32, 0i32);
    for r in (0..=255u8).step_by(5) {
        for g in (0..=255u8).step_by(5) {
            for b in (0..=255u8).step_by(5) {
                let (h, s, v) = rgb_to_hsv(r, g, b);
                let (rf, gf, bf) = (r as f64, g as f64, b as f64);
                let max = rf.max(gf).max(bf);
                let min = rf.min(gf).min(bf);
                assert_eq!(v as f64, max);
                let s_ref = if max == 0.0 { 0.0 } else { 255.0 * (max - min) / max };
                worst.0 = worst.0.max((s as f64 - s_ref).abs().ceil() as i32);
                if max > min {
                    let d = max - min;
                    let deg = if max == rf {
                        60.0 * (gf - bf) / d
                    } else if max == gf {
                        120.0 + 60.0 * (bf - rf) / d
                    } else {
                        240.0 + 60.0 * (rf - gf) / d
                    };
                    let h_ref = deg.rem_euclid(360.0) / 2.0;
                    // Circular distance in half degrees.
                    let diff = (h as f64 - h_ref).abs();
                    worst.1 = worst.1.max(diff.min(180.0 - diff).ceil() as i32);
                }
            }
        }
    }
    assert!(worst.0 <= 1 && worst.1 <= 1, "worst saturation/hue error {worst:?}");
}
