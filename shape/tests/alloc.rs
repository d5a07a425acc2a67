//! The hot path does not allocate: a counting global allocator around `extract`.
//! (Its own test binary, because the global allocator is process-wide.)

#![allow(clippy::unwrap_used, clippy::needless_range_loop)]

use shapeservo_shape::{shapes, FeatureExtractor, FeatureSpec, ShapeKind};
use stats_alloc::{Region, StatsAlloc, INSTRUMENTED_SYSTEM};
use std::alloc::System;

#[global_allocator]
static GLOBAL: &StatsAlloc<System> = &INSTRUMENTED_SYSTEM;

#[test]
fn extract_does_not_allocate() {
    let cables = shapes::cables(4, 64, 0.0005, 1).unwrap();
    let contours = shapes::contours(4, 64, 0.0005, 2).unwrap();
    let sheets = shapes::sheets(4, 32, 0.0005, 3).unwrap();
    let mut surface_lsm = FeatureSpec::table3(ShapeKind::Surface).params().clone();
    surface_lsm.method = shapeservo_shape::FitMethod::Lsm;
    surface_lsm.support_radius = None;
    surface_lsm.pca_components = None;
    let cases = [
        (FeatureSpec::table3(ShapeKind::Centerline), &cables),
        (FeatureSpec::table3(ShapeKind::Contour).with_pca_from(&contours).unwrap(), &contours),
        (FeatureSpec::table3(ShapeKind::Surface).with_normalisation(shapes::SHEET_BOX).unwrap(), &sheets),
        (FeatureSpec::new(surface_lsm).unwrap().with_normalisation(shapes::SHEET_BOX).unwrap(), &sheets),
        (FeatureSpec::table3(ShapeKind::Rigid), &sheets),
    ];
    for (spec, set) in cases {
        let mut ex = FeatureExtractor::new(&spec).unwrap();
        let mut out = vec![0.0; spec.feature_dim()];
        ex.extract(&set[0], &mut out).unwrap(); // warm
        let region = Region::new(GLOBAL);
        for shape in set.iter() {
            ex.extract(shape, &mut out).unwrap();
        }
        let stats = region.change();
        assert_eq!(stats.allocations, 0, "{:?} allocated: {stats:?}", spec.kind());
        assert_eq!(stats.reallocations, 0, "{:?}", spec.kind());
        assert!(out.iter().all(|v| v.is_finite()));
    }
    // Resampling a polyline inside the extractor does not allocate either.
    let spec = FeatureSpec::table3(ShapeKind::Centerline);
    let mut ex = FeatureExtractor::new(&spec).unwrap();
    let dense = shapes::cables(1, 300, 0.0, 5).unwrap().remove(0);
    let mut out = vec![0.0; spec.feature_dim()];
    ex.extract_polyline(&dense, &mut out).unwrap();
    let region = Region::new(GLOBAL);
    ex.extract_polyline(&dense, &mut out).unwrap();
    assert_eq!(region.change().allocations, 0);
    // The counter works: a convenience call that allocates is seen.
    let region = Region::new(GLOBAL);
    let v = ex.features(&cables[0]).unwrap();
    assert!(region.change().allocations >= 1);
    assert_eq!(v.len(), 18);
}
