#![allow(clippy::unwrap_used, clippy::panic)]
//! The sim source against the simulator's own ground truth.

use nalgebra::Vector3;
use shapeservo_edge_camera::{
    CameraError, Extraction, ExtractionConfig, Extractor, FilledFrom, FrameSource, FusedShape, Fusion, FusionConfig,
    HsvRange, NearestPointRegistrar, ShapeSpec, SimSource,
};
use shapeservo_sim::{ObjectKind, Scenario};

fn sim_config() -> ExtractionConfig {
    ExtractionConfig {
        shape: ShapeSpec::Centerline { num_points: 32 },
        object: HsvRange { h_min: 100, h_max: 122, s_min: 140, s_max: 255, v_min: 90, v_max: 255 },
        marker: Some(HsvRange { h_min: 52, h_max: 76, s_min: 110, s_max: 255, v_min: 60, v_max: 255 }),
        min_object_px: 150,
        surface_offset_m: 0.005,
        ..ExtractionConfig::default()
    }
}

#[test]
fn sim_cable_is_extracted_close_to_the_truth_from_the_gripper_end() {
    let mut scenario = Scenario::default_for(ObjectKind::Cable);
    scenario.sample_points = 32;
    let mut source = SimSource::new(&scenario, 0.1, Some(3)).unwrap();
    source.set_velocity(Vector3::new(0.01, 0.0, 0.005));
    let mut ex = Extractor::new(sim_config()).unwrap();
    let mut frames = 0;
    while let Some(frame) = source.next_frame().unwrap() {
        frames += 1;
        let truth = source.ground_truth().unwrap();
        let Extraction::Usable(shape) = ex.extract(&frame).unwrap() else { panic!("unusable sim frame") };
        assert_eq!(shape.points.len(), 32);
        // The sim orders the cable from the gripper end too; the marker hides
        // the last centimetre or so of it.
        let (first, last) = (truth.points_camera[0], truth.points_camera[31]);
        assert!((shape.points[0] - first).norm() < 0.03, "start {} m off", (shape.points[0] - first).norm());
        assert!((shape.points[0] - first).norm() < (shape.points[0] - last).norm());
        assert!((shape.points[31] - last).norm() < 0.01);
        // Every point lies on the true cable axis.
        let iso = source.world().camera_from_world();
        let dense: Vec<_> = source.world().object_points(1000).unwrap().iter().map(|p| iso * p).collect();
        let dist = |p: &nalgebra::Point3<f64>| dense.iter().map(|q| (p - q).norm()).fold(f64::INFINITY, f64::min);
        let mean = shape.points.iter().map(dist).sum::<f64>() / 32.0;
        assert!(mean < 0.002, "mean distance to the axis {mean} m");
    }
    assert_eq!(frames, 3);
    assert!(source.next_frame().unwrap().is_none());
}

#[test]
fn the_sim_loop_contour_runs_once_around_in_the_truths_order() {
    // The sim's gripper pinches the loop at its top, and its marker hides the
    // ring's whole width there.
    let mut scenario = Scenario::default_for(ObjectKind::Loop);
    scenario.sample_points = 64;
    let mut source = SimSource::new(&scenario, 0.1, Some(3)).unwrap();
    source.set_velocity(Vector3::new(0.005, 0.0, -0.005));
    let config = ExtractionConfig { shape: ShapeSpec::Contour { num_points: 64 }, surface_offset_m: 0.009, ..sim_config() };
    let mut ex = Extractor::new(config).unwrap();
    let mut direction = None;
    while let Some(frame) = source.next_frame().unwrap() {
        let truth = source.ground_truth().unwrap();
        let Extraction::Usable(shape) = ex.extract(&frame).unwrap() else { panic!("unusable sim frame") };
        assert!(shape.is_fully_visible(), "{:?}", shape.occlusion);
        // The nearest true point of each contour point steps once around the
        // truth's 64 points, all steps the same way.
        let nearest = |p: &nalgebra::Point3<f64>| {
            (0..64).min_by(|&a, &b| (truth.points_camera[a] - p).norm().total_cmp(&(truth.points_camera[b] - p).norm())).unwrap() as i64
        };
        let idx: Vec<i64> = shape.points.iter().map(nearest).collect();
        let steps: Vec<i64> = (0..64).map(|i| (idx[(i + 1) % 64] - idx[i] + 64 + 32) % 64 - 32).collect();
        let sign = steps.iter().sum::<i64>().signum();
        assert_eq!(steps.iter().sum::<i64>().abs(), 64, "not once around: {idx:?}");
        assert!(steps.iter().all(|s| s * sign >= 0 && s.abs() <= 3), "{idx:?}");
        assert_eq!(*direction.get_or_insert(sign), sign, "direction changed");
        // The contour is the tube's outline: one tube radius off its axis.
        let mean = shape.points.iter().zip(&idx).map(|(p, &i)| (p - truth.points_camera[i as usize]).norm()).sum::<f64>() / 64.0;
        assert!(mean < 0.015, "mean distance to the nearest true point {mean} m");
    }
}

#[test]
fn bad_time_step_is_rejected() {
    let scenario = Scenario::default_for(ObjectKind::Cable);
    assert!(matches!(SimSource::new(&scenario, 0.0, None), Err(CameraError::InvalidConfig { .. })));
}

#[test]
fn seed_sets_the_hold_prior_and_rejects_wrong_sizes() {
    let mut fusion = Fusion::new(FusionConfig { num_points: 4, ..FusionConfig::default() }, NearestPointRegistrar::default()).unwrap();
    let shape = |n: usize| FusedShape {
        seq: 0,
        timestamp_ns: 0,
        points: vec![nalgebra::Point3::new(0.0, 0.0, 1.0); n],
        visible: vec![true; n],
        filled_from: FilledFrom::None,
    };
    assert!(matches!(fusion.seed(shape(3)), Err(CameraError::InvalidPrior(_))));
    fusion.seed(shape(4)).unwrap();
    assert_eq!(fusion.last().unwrap().points.len(), 4);
}
