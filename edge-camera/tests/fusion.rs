#![allow(clippy::unwrap_used, clippy::panic)]
mod common;

use common::*;
use nalgebra::{Point3, Vector3};
use shapeservo_edge_camera::{
    CameraError, ExtractedShape, ExtractionConfig, Extraction, Extractor, FilledFrom, FusedShape, Fusion, FusionConfig, FusionOutcome,
    FusionUnusable, NearestPointRegistrar, Prediction, ShapeSpec, Unusable,
};

const N: usize = 64;

fn extract(scene: &Scene, seq: u64) -> Extraction {
    let mut ex = Extractor::new(ExtractionConfig { shape: ShapeSpec::Centerline { num_points: N }, ..ExtractionConfig::default() }).unwrap();
    ex.extract(&scene.frame(seq)).unwrap()
}

fn occluded_scene() -> Scene {
    let mut s = cable_scene();
    s.rect(280, 100, 350, 400, BROWN, 0.6);
    s
}

fn fusion() -> Fusion<NearestPointRegistrar> {
    Fusion::new(FusionConfig { num_points: N, ..FusionConfig::default() }, NearestPointRegistrar::default()).unwrap()
}

fn fused(o: FusionOutcome) -> FusedShape {
    match o {
        FusionOutcome::Fused(f) => f,
        FusionOutcome::Unusable(u) => panic!("unusable: {u:?}"),
    }
}

fn truth() -> Vec<Point3<f64>> {
    truth_resampled(&cable_points(), N, false)
}

fn prediction(seq: u64, received_at_ns: u64, points: Vec<Point3<f64>>) -> Prediction {
    Prediction { model_id: "spn-test".into(), seq, points, received_at_ns }
}

#[test]
fn fully_visible_frame_needs_no_prior() {
    let mut f = fusion();
    let out = fused(f.fuse(0, 0, &extract(&cable_scene(), 0)).unwrap());
    assert_eq!(out.filled_from, FilledFrom::None);
    assert!(out.visible.iter().all(|&v| v));
    assert_eq!(out.points.len(), N);
}

#[test]
fn occlusion_without_any_prior_is_unusable() {
    let mut f = fusion();
    let out = f.fuse(0, 0, &extract(&occluded_scene(), 0)).unwrap();
    assert_eq!(out, FusionOutcome::Unusable(FusionUnusable::NoPrior));
}

#[test]
fn a_few_hidden_points_are_interpolated_without_a_prior_only_when_allowed_and_self_occluded() {
    let extraction = extract(&occluded_scene(), 0);
    let Extraction::Usable(shape) = &extraction else { panic!("unusable") };
    let hidden = 1.0 - shape.visible_fraction();
    assert!(hidden > 0.05, "the scene hides {hidden}");
    // The same points hidden by nothing but the gripper or the object itself.
    let own = Extraction::Usable(ExtractedShape { self_occluded: shape.visible.iter().map(|v| !v).collect(), ..shape.clone() });
    // Allowed up to more than is hidden: taken as extracted, the hidden points still flagged.
    let allow = FusionConfig { num_points: N, interpolate_up_to_fraction: hidden + 0.01, ..FusionConfig::default() };
    let mut f = Fusion::new(allow, NearestPointRegistrar::default()).unwrap();
    let out = fused(f.fuse(0, 0, &own).unwrap());
    assert_eq!(out.filled_from, FilledFrom::None);
    assert_eq!(out.points, shape.points);
    assert_eq!(out.visible, shape.visible);
    // Hidden by the scene's occluder: a prior is needed however few they are.
    let mut f = Fusion::new(allow, NearestPointRegistrar::default()).unwrap();
    assert!(shape.self_occluded.iter().all(|s| !s));
    assert_eq!(f.fuse(0, 0, &extraction).unwrap(), FusionOutcome::Unusable(FusionUnusable::NoPrior));
    // Allowed up to less than is hidden: a prior is needed, as by default.
    let strict = FusionConfig { num_points: N, interpolate_up_to_fraction: hidden - 0.01, ..FusionConfig::default() };
    let mut f = Fusion::new(strict, NearestPointRegistrar::default()).unwrap();
    assert_eq!(f.fuse(0, 0, &own).unwrap(), FusionOutcome::Unusable(FusionUnusable::NoPrior));
    let bad = FusionConfig { interpolate_up_to_fraction: 0.9, ..FusionConfig::default() };
    assert!(Fusion::new(bad, NearestPointRegistrar::default()).is_err());
}

#[test]
fn a_contour_keeps_its_order_when_its_start_jumps_or_its_direction_flips() {
    let n = 64;
    let circle = |scale: f64| -> Vec<Point3<f64>> {
        (0..n)
            .map(|i| {
                let a = i as f64 / n as f64 * std::f64::consts::TAU;
                Point3::new(0.1 * scale * a.cos(), 0.1 * scale * a.sin(), 0.5)
            })
            .collect()
    };
    let last = circle(1.0);
    // Reversed and started 10 points later, and a little larger: put back in last's order.
    let moved = circle(1.02);
    let mut points: Vec<Point3<f64>> = (0..n).map(|i| moved[(10 + n - i) % n]).collect();
    let mut visible: Vec<bool> = (0..n).map(|i| i != 3).collect();
    shapeservo_edge_camera::keep_closed_order(&mut points, &mut visible, &last);
    assert_eq!(points, moved);
    // The hidden flag travels with its point: extracted index 3 is contour point 7.
    assert_eq!(visible.iter().position(|v| !v), Some(7));
    // Already in order: untouched.
    let mut same = moved.clone();
    let mut flags = vec![true; n];
    shapeservo_edge_camera::keep_closed_order(&mut same, &mut flags, &last);
    assert_eq!(same, moved);
}

#[test]
fn fresh_prediction_fills_the_hidden_part() {
    let mut f = fusion();
    let ts = 100_000_000;
    f.offer_prediction(prediction(1, ts + 10_000_000, truth())).unwrap();
    let out = fused(f.fuse(1, ts, &extract(&occluded_scene(), 1)).unwrap());
    assert_eq!(out.filled_from, FilledFrom::Prediction { model_id: "spn-test".into(), seq: 1 });
    let hidden: Vec<usize> = (0..N).filter(|&i| !out.visible[i]).collect();
    assert!(!hidden.is_empty() && hidden.len() < N / 2, "{hidden:?}");
    // The hidden points lie where the occluder is.
    for &i in &hidden {
        let (u, _) = intrinsics().project(&out.points[i]).unwrap();
        assert!((270.0..=360.0).contains(&u), "point {i} hidden at u = {u}");
    }
    let max = max_error(&out.points, &truth());
    assert!(max < 0.005, "max error {max} m with a perfect prior");
}

#[test]
fn late_prediction_falls_back_to_hold() {
    let mut f = fusion();
    // Frame 0 fully visible becomes the hold prior.
    fused(f.fuse(0, 0, &extract(&cable_scene(), 0)).unwrap());
    let ts = 100_000_000;
    // Arrives 80 ms after frame 1: past the 50 ms deadline.
    let shifted: Vec<_> = truth().iter().map(|p| p + Vector3::new(0.0, 0.05, 0.0)).collect();
    f.offer_prediction(prediction(1, ts + 80_000_000, shifted)).unwrap();
    let out = fused(f.fuse(1, ts, &extract(&occluded_scene(), 1)).unwrap());
    assert_eq!(out.filled_from, FilledFrom::Hold);
    assert!(max_error(&out.points, &truth()) < 0.006);
}

#[test]
fn of_two_predictions_for_a_frame_the_first_to_arrive_fills_it() {
    let mut f = fusion();
    fused(f.fuse(0, 0, &extract(&cable_scene(), 0)).unwrap());
    let ts = 100_000_000;
    let first = Prediction { model_id: "spn-a".into(), ..prediction(1, ts + 5_000_000, truth()) };
    let second = Prediction { model_id: "spn-b".into(), ..prediction(1, ts + 8_000_000, truth()) };
    f.offer_prediction(first).unwrap();
    f.offer_prediction(second).unwrap();
    let out = fused(f.fuse(1, ts, &extract(&occluded_scene(), 1)).unwrap());
    assert_eq!(out.filled_from, FilledFrom::Prediction { model_id: "spn-a".into(), seq: 1 });
    // One for a later frame still replaces the one kept.
    f.offer_prediction(Prediction { model_id: "spn-a".into(), ..prediction(2, 0, truth()) }).unwrap();
    f.offer_prediction(Prediction { model_id: "spn-b".into(), ..prediction(3, 0, truth()) }).unwrap();
    let out = fused(f.fuse(3, 300_000_000, &extract(&occluded_scene(), 3)).unwrap());
    assert_eq!(out.filled_from, FilledFrom::Prediction { model_id: "spn-b".into(), seq: 3 });
}

#[test]
fn prediction_for_another_frame_is_not_used() {
    let mut f = fusion();
    fused(f.fuse(0, 0, &extract(&cable_scene(), 0)).unwrap());
    f.offer_prediction(prediction(2, 0, truth())).unwrap();
    let out = fused(f.fuse(1, 100_000_000, &extract(&occluded_scene(), 1)).unwrap());
    assert_eq!(out.filled_from, FilledFrom::Hold);
    // The prediction for frame 2 is kept for frame 2.
    let out = fused(f.fuse(2, 200_000_000, &extract(&occluded_scene(), 2)).unwrap());
    assert!(matches!(out.filled_from, FilledFrom::Prediction { seq: 2, .. }));
}

#[test]
fn hold_expires_after_too_many_frames() {
    let mut f = Fusion::new(
        FusionConfig { num_points: N, max_consecutive_holds: 2, ..FusionConfig::default() },
        NearestPointRegistrar::default(),
    )
    .unwrap();
    fused(f.fuse(0, 0, &extract(&cable_scene(), 0)).unwrap());
    let occluded = extract(&occluded_scene(), 1);
    for seq in 1..=2 {
        assert_eq!(fused(f.fuse(seq, seq * 100_000_000, &occluded).unwrap()).filled_from, FilledFrom::Hold);
    }
    assert_eq!(f.fuse(3, 300_000_000, &occluded).unwrap(), FusionOutcome::Unusable(FusionUnusable::HoldExpired { holds: 2 }));
    // A clear frame resets the count.
    fused(f.fuse(4, 400_000_000, &extract(&cable_scene(), 4)).unwrap());
    assert_eq!(fused(f.fuse(5, 500_000_000, &occluded).unwrap()).filled_from, FilledFrom::Hold);
}

#[test]
fn unusable_extraction_passes_through() {
    let mut f = fusion();
    let e = Extraction::Unusable(Unusable::NoDepth);
    assert_eq!(f.fuse(0, 0, &e).unwrap(), FusionOutcome::Unusable(FusionUnusable::Extraction(Unusable::NoDepth)));
}

#[test]
fn bad_predictions_are_rejected() {
    let mut f = fusion();
    let e = f.offer_prediction(prediction(1, 0, truth()[..10].to_vec())).unwrap_err();
    assert!(matches!(e, CameraError::InvalidPrior(_)));
    let mut pts = truth();
    pts[3].x = f64::NAN;
    assert!(matches!(f.offer_prediction(prediction(1, 0, pts)), Err(CameraError::InvalidPrior(_))));
}

#[test]
fn invalid_fusion_config_is_rejected() {
    let bad = FusionConfig { num_points: 1, ..FusionConfig::default() };
    assert!(matches!(Fusion::new(bad, NearestPointRegistrar::default()), Err(CameraError::InvalidConfig { .. })));
    let bad = FusionConfig { min_supported_fraction: 1.5, ..FusionConfig::default() };
    assert!(Fusion::new(bad, NearestPointRegistrar::default()).is_err());
    let parsed: Result<FusionConfig, _> = serde_json::from_str(r#"{"num_points": 64, "deadline": 3}"#);
    assert!(parsed.is_err());
    let parsed: FusionConfig = serde_json::from_str(r#"{"num_points": 32, "prediction_deadline_ns": 1000}"#).unwrap();
    assert_eq!(parsed.num_points, 32);
    assert!(parsed.validate().is_ok());
}

/// `correct_predictions` reads a name, or the boolean configs held before the names; an
/// unknown name is refused, and a registrar written out reads back the same.
#[test]
fn the_prediction_shift_reads_names_and_the_old_booleans() {
    use shapeservo_edge_camera::PredictionShift;
    let read = |value: &str| {
        serde_json::from_str::<NearestPointRegistrar>(&format!(
            r#"{{"match_radius_m": 0.02, "end_tolerance_m": 0.003, "neighbours": 4, "correct_predictions": {value}}}"#
        ))
        .map(|r| r.correct_predictions)
    };
    assert_eq!(read(r#""none""#).unwrap(), PredictionShift::None);
    assert_eq!(read(r#""surfaces""#).unwrap(), PredictionShift::Surfaces);
    assert_eq!(read(r#""all""#).unwrap(), PredictionShift::All);
    assert_eq!(read("true").unwrap(), PredictionShift::All);
    assert_eq!(read("false").unwrap(), PredictionShift::None);
    assert!(read(r#""some""#).is_err());
    let absent: NearestPointRegistrar =
        serde_json::from_str(r#"{"match_radius_m": 0.02, "end_tolerance_m": 0.003, "neighbours": 4}"#).unwrap();
    assert_eq!(absent.correct_predictions, PredictionShift::None);
    let all = NearestPointRegistrar { correct_predictions: PredictionShift::Surfaces, ..NearestPointRegistrar::default() };
    let back: NearestPointRegistrar = serde_json::from_str(&serde_json::to_string(&all).unwrap()).unwrap();
    assert_eq!(back, all);
    assert_eq!("surfaces".parse::<PredictionShift>(), Ok(PredictionShift::Surfaces));
    assert!("true".parse::<PredictionShift>().is_err());
}

#[test]
fn shape_crate_registrar_fills_from_a_shifted_prediction() {
    use shapeservo_edge_camera::ShapeRegistrar;
    use shapeservo_shape::{Alignment, RegistrationParams};
    let registrar = ShapeRegistrar {
        params: RegistrationParams { gate_m: 0.01, alignment: Alignment::Translation, ..RegistrationParams::default() },
    };
    let mut f = Fusion::new(FusionConfig { num_points: N, ..FusionConfig::default() }, registrar).unwrap();
    // A prediction 8 mm off: the translation alignment takes it back onto the seen part.
    let shifted: Vec<_> = truth().iter().map(|p| p + Vector3::new(0.008, -0.004, 0.0)).collect();
    f.offer_prediction(prediction(1, 0, shifted)).unwrap();
    let out = fused(f.fuse(1, 0, &extract(&occluded_scene(), 1)).unwrap());
    assert!(matches!(out.filled_from, FilledFrom::Prediction { .. }));
    let hidden = out.visible.iter().filter(|v| !**v).count();
    assert!(hidden > 0 && hidden < N / 2, "{hidden} hidden");
    let max = max_error(&out.points, &truth());
    assert!(max < 0.006, "max error {max} m");
}

/// The fused curve resampled along its length: equal spacing, the first point (and, open,
/// the last) kept, and a point visible only on a segment seen at both ends.
#[test]
fn a_fused_curve_is_resampled_equally_along_its_length() {
    let p = |x: f64, y: f64| Point3::new(x, y, 0.0);
    // An open polyline along x, its points bunched at the start: 0, 0.1, 0.2, 0.3, 3.
    let open = [p(0.0, 0.0), p(0.1, 0.0), p(0.2, 0.0), p(0.3, 0.0), p(3.0, 0.0)];
    let (points, visible) = shapeservo_edge_camera::resample_by_length(&open, &[true, true, true, false, true], false);
    let xs: Vec<f64> = points.iter().map(|q| q.x).collect();
    for (x, want) in xs.iter().zip([0.0, 0.75, 1.5, 2.25, 3.0]) {
        assert!((x - want).abs() < 1e-12, "{xs:?}");
    }
    // 0.75 … 2.25 lie on the segment from the hidden fourth point.
    assert_eq!(visible, [true, false, false, false, false]);
    // A closed unit square given by 4 corners and 4 more points on its first side only.
    let square = [
        p(0.0, 0.0), p(0.25, 0.0), p(0.5, 0.0), p(0.75, 0.0), p(1.0, 0.0), p(1.0, 1.0), p(0.0, 1.0), p(0.0, 0.5),
    ];
    let (points, _) = shapeservo_edge_camera::resample_by_length(&square, &[true; 8], true);
    // Perimeter 4, so a point every 0.5 from the first corner round.
    let want = [p(0.0, 0.0), p(0.5, 0.0), p(1.0, 0.0), p(1.0, 0.5), p(1.0, 1.0), p(0.5, 1.0), p(0.0, 1.0), p(0.0, 0.5)];
    for (got, w) in points.iter().zip(want) {
        assert!((got - w).norm() < 1e-12, "{points:?}");
    }
}

/// Resampled to a known length, a hidden stretch that came out too long is shrunk in the
/// measure, so the seen points after it keep their places along the object; without the
/// length they slide back by the excess.
#[test]
fn a_hidden_stretch_of_the_wrong_length_does_not_move_the_seen_points_after_it() {
    let p = |x: f64, y: f64| Point3::new(x, y, 0.0);
    // A 5-unit curve along x, seen at 0..=2 and 3..=5, whose hidden middle came out as a
    // detour of length 2 (up 0.5, along 1, down 0.5) instead of 1.
    let fused = [p(0.0, 0.0), p(1.0, 0.0), p(2.0, 0.0), p(2.0, 0.5), p(3.0, 0.5), p(3.0, 0.0), p(4.0, 0.0), p(5.0, 0.0)];
    let seen = [true, true, true, false, false, true, true, true];
    let (kept, _) = shapeservo_edge_camera::resample_to_length(&fused, &seen, false, Some(5.0));
    let (slid, _) = shapeservo_edge_camera::resample_by_length(&fused, &seen, false);
    // Seven steps: 5/7 apart in the measure. The sixth point, 30/7 along, is seen: at
    // x = 30/7 with the length, at 6·6/7 − 1 (the detour's extra unit) without.
    assert!((kept[6] - p(30.0 / 7.0, 0.0)).norm() < 1e-12, "{kept:?}");
    assert!((slid[6] - p(36.0 / 7.0 - 1.0, 0.0)).norm() < 1e-12, "{slid:?}");
    // A factor outside 0.5–2 is not applied: the polyline's own measure.
    let (far, _) = shapeservo_edge_camera::resample_to_length(&fused, &seen, false, Some(20.0));
    assert_eq!(far, slid);
}

/// A prediction slid along the curve (every point 6 mm towards the far end) snaps onto the
/// seen runs where it lies along them, so the fused curve would begin 6 mm late and every
/// resampled point, seen ones too, would move along the object. Anchored at the seen start
/// (the default), the fused curve begins where the camera saw it begin.
#[test]
fn a_prediction_slid_along_the_curve_is_put_back_at_the_seen_ends() {
    let truth = truth();
    let slide = 0.006;
    let slid: Vec<Point3<f64>> = (0..N)
        .map(|i| {
            let tangent = (truth[(i + 1).min(N - 1)] - truth[i.saturating_sub(1)]).normalize();
            truth[i] + tangent * slide
        })
        .collect();
    let seen_error = |prior: &[Point3<f64>], anchor: bool| {
        let mut f =
            Fusion::new(FusionConfig { num_points: N, anchor_seen_ends: anchor, ..FusionConfig::default() }, NearestPointRegistrar::default())
                .unwrap();
        f.offer_prediction(prediction(1, 0, prior.to_vec())).unwrap();
        let out = fused(f.fuse(1, 0, &extract(&occluded_scene(), 1)).unwrap());
        assert!(matches!(out.filled_from, FilledFrom::Prediction { .. }));
        assert_eq!(out.points.len(), N);
        let seen: Vec<usize> = (0..N).filter(|&i| out.visible[i]).collect();
        assert!(seen.len() > N / 2, "{} seen", seen.len());
        seen.iter().map(|&i| (out.points[i] - truth[i]).norm()).sum::<f64>() / seen.len() as f64
    };
    // The extraction's own error, with the truth itself as the prediction.
    let floor = seen_error(&truth, true);
    let (anchored, unanchored) = (seen_error(&slid, true), seen_error(&slid, false));
    eprintln!(
        "seen points from the truth: {:.2} mm with the true prior, {:.2} mm slid and anchored, {:.2} mm slid without",
        floor * 1e3,
        anchored * 1e3,
        unanchored * 1e3
    );
    assert!(anchored < floor + 0.0005, "seen points {:.2} mm from the truth, anchored", anchored * 1e3);
    assert!(unanchored > floor + 0.0015, "seen points {:.2} mm from the truth without the anchor", unanchored * 1e3);
}

/// `anchor_ends` on hand-made curves: a start inside the curve's first seen stretch drops
/// what lies before it, one beyond its first point goes in front, one too far is not used;
/// the end is the same from the other side; a contour turns to begin at its start.
#[test]
fn anchor_ends_puts_a_curve_between_its_seen_ends() {
    use shapeservo_edge_camera::anchor_ends;
    let p = |x: f64, y: f64| Point3::new(x, y, 0.0);
    let line = [p(-0.01, 0.0), p(0.01, 0.0), p(0.02, 0.0), p(0.03, 0.0), p(0.04, 0.0)];
    let seen = [true, true, false, true, true];
    // The start at 0 lies on the first segment: the point before it is dropped.
    let (pts, vis) = anchor_ends(&line, &seen, false, Some(p(0.0, 0.0)), None);
    assert_eq!(pts, [p(0.0, 0.0), p(0.01, 0.0), p(0.02, 0.0), p(0.03, 0.0), p(0.04, 0.0)]);
    assert_eq!(vis, seen);
    // A start before the first point is put in front of it.
    let (pts, vis) = anchor_ends(&line, &seen, false, Some(p(-0.015, 0.0)), None);
    assert_eq!(pts[0], p(-0.015, 0.0));
    assert_eq!(pts[1..], line);
    assert_eq!(vis, [true, true, true, false, true, true]);
    // An end at 0.035 drops the last point; one 3 cm off the curve is not used.
    let (pts, _) = anchor_ends(&line, &seen, false, None, Some(p(0.035, 0.0)));
    assert_eq!(pts.last(), Some(&p(0.035, 0.0)));
    assert_eq!(pts.len(), 5);
    let (pts, _) = anchor_ends(&line, &seen, false, Some(p(0.0, 0.03)), Some(p(0.04, 0.03)));
    assert_eq!(pts, line);
    // A start that lies only past the hidden point, even within reach of the first seen
    // stretch's far end, is not on that stretch.
    let (pts, _) = anchor_ends(&line, &seen, false, Some(p(0.025, 0.0)), None);
    assert_eq!(pts, line);
    // A closed square turns to begin at its start, on its third side.
    let square = [p(0.0, 0.0), p(0.01, 0.0), p(0.01, 0.01), p(0.0, 0.01)];
    let (pts, vis) = anchor_ends(&square, &[true; 4], true, Some(p(0.005, 0.01)), None);
    assert_eq!(pts, [p(0.005, 0.01), p(0.0, 0.01), p(0.0, 0.0), p(0.01, 0.0), p(0.01, 0.01)]);
    assert_eq!(vis, [true; 5]);
}
