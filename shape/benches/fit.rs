//! Per-fit cost of the Table 3 configurations and of the helpers the camera node calls
//! every frame. Single thread, timed in thread CPU time (see thread_time.rs).

mod thread_time;

use criterion::{criterion_group, criterion_main, Criterion};
use thread_time::ThreadTime;
use nalgebra::Vector3;
use shapeservo_shape::{
    farthest_point_sampling, register_to_prior, resample_polyline_into, shapes, FeatureExtractor, FeatureSpec,
    ObservedOrder, RegistrationParams, ShapeKind,
};
use std::hint::black_box;

fn fits(c: &mut Criterion<ThreadTime>) {
    let cables = shapes::cables(16, 64, 0.0005, 1).unwrap_or_default();
    let contours = shapes::contours(16, 64, 0.0005, 2).unwrap_or_default();
    let sheets = shapes::sheets(16, 32, 0.0005, 3).unwrap_or_default();
    let specs = [
        ("lsm_centerline_bernstein_N64_n5", Ok(FeatureSpec::table3(ShapeKind::Centerline)), &cables),
        (
            "mls_contour_trig_N64_n4_m1",
            FeatureSpec::table3(ShapeKind::Contour).with_pca_from(&contours),
            &contours,
        ),
        (
            "mls_surface_poly_N32_n2x2_m1",
            FeatureSpec::table3(ShapeKind::Surface).with_normalisation(shapes::SHEET_BOX),
            &sheets,
        ),
        ("rigid_N32_3anchors", Ok(FeatureSpec::table3(ShapeKind::Rigid)), &sheets),
    ];
    let mut group = c.benchmark_group("extract");
    for (name, spec, set) in specs {
        let Ok(spec) = spec else { continue };
        let Ok(mut ex) = FeatureExtractor::new(&spec) else { continue };
        let mut out = vec![0.0; spec.feature_dim()];
        let mut k = 0;
        group.bench_function(name, |b| {
            b.iter(|| {
                k = (k + 1) % set.len();
                let _ = black_box(ex.extract(black_box(&set[k]), &mut out));
            })
        });
    }
    group.finish();

    let mut group = c.benchmark_group("setup");
    group.bench_function("new_mls_contour_trig_N64_n4_m1", |b| {
        let spec = FeatureSpec::table3(ShapeKind::Contour);
        b.iter(|| black_box(FeatureExtractor::new(black_box(&spec)).is_ok()))
    });
    group.finish();
}

fn helpers(c: &mut Criterion<ThreadTime>) {
    let dense = shapes::cables(1, 400, 0.0005, 4).unwrap_or_default().pop().unwrap_or_default();
    let prior = shapes::cables(1, 64, 0.0, 4).unwrap_or_default().pop().unwrap_or_default();
    let mut group = c.benchmark_group("helpers");
    let mut out = vec![nalgebra::Point3::origin(); 64];
    group.bench_function("resample_400_to_64", |b| {
        b.iter(|| black_box(resample_polyline_into(black_box(&dense), false, &mut out).is_ok()))
    });
    group.bench_function("fps_400_to_100", |b| b.iter(|| black_box(farthest_point_sampling(black_box(&dense), 100))));
    // 60 % of a cable visible (240 dense points), prior 64 points lagging by 2 mm.
    let seen: Vec<_> = dense[..240].to_vec();
    let lagged: Vec<_> = prior.iter().map(|p| p - Vector3::new(0.002, 0.0, 0.0)).collect();
    let params = RegistrationParams { gate_m: 0.01, observed_order: ObservedOrder::Open, ..Default::default() };
    group.bench_function("register_240_to_64", |b| {
        b.iter(|| black_box(register_to_prior(black_box(&seen), black_box(&lagged), &params).is_ok()))
    });
    group.finish();
}

criterion_group! {
    name = benches;
    config = Criterion::default().with_measurement(ThreadTime);
    targets = fits, helpers
}
criterion_main!(benches);
