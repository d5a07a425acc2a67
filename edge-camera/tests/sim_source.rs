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
