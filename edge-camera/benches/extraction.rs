#![allow(clippy::unwrap_used, clippy::panic)]
//! Extraction of one 640×480 frame: mask, morphology, skeleton or boundary,
//! ordering, deprojection and 3D resampling, single thread.

#[path = "../tests/common/mod.rs"]
mod common;

use std::hint::black_box;

use common::*;
use criterion::{criterion_group, criterion_main, Criterion};
use shapeservo_edge_camera::{
    Extraction, ExtractionConfig, Extractor, Fusion, FusionConfig, NearestPointRegistrar, ShapeSpec,
};

fn extractor(shape: ShapeSpec) -> Extractor {
    match Extractor::new(ExtractionConfig { shape, ..ExtractionConfig::default() }) {
        Ok(e) => e,
        Err(e) => panic!("config: {e}"),
    }
}

fn bench(c: &mut Criterion) {
    let cable = cable_scene().frame(0);
    let mut occluded = cable_scene();
    occluded.rect(280, 100, 350, 400, BROWN, 0.6);
    let occluded = occluded.frame(1);
    let mut ring = Scene::new();
    ring.ring((320.0, 240.0), 70.0, 100.0, RED, object_depth);
    ring.disc((320.0, 132.0), 8.0, GREEN, 0.78);
    let ring = ring.frame(0);
    let pinched = pinched_ring_scene().frame(0);
    let mut sheet = Scene::new();
    sheet.quad([(200.0, 150.0), (460.0, 160.0), (450.0, 350.0), (210.0, 340.0)], RED, object_depth);
    let sheet = sheet.frame(0);

    let mut g = c.benchmark_group("extract_640x480");
    let mut ex = extractor(ShapeSpec::Centerline { num_points: 64 });
    g.bench_function("centerline_n64", |b| b.iter(|| ex.extract(black_box(&cable))));
    g.bench_function("centerline_n64_occluded", |b| b.iter(|| ex.extract(black_box(&occluded))));
    let mut ex = extractor(ShapeSpec::Contour { num_points: 64 });
    g.bench_function("contour_n64", |b| b.iter(|| ex.extract(black_box(&ring))));
    g.bench_function("contour_n64_pinched", |b| b.iter(|| ex.extract(black_box(&pinched))));
    let mut ex = extractor(ShapeSpec::Surface { rows: 4, cols: 8 });
    g.bench_function("surface_4x8", |b| b.iter(|| ex.extract(black_box(&sheet))));
    g.finish();

    let mut ex = extractor(ShapeSpec::Centerline { num_points: 64 });
    let (Ok(Extraction::Usable(clear)), Ok(partial)) = (ex.extract(&cable), ex.extract(&occluded)) else {
        panic!("bench scenes must extract");
    };
    let mut g = c.benchmark_group("fusion");
    g.bench_function("register_hold_n64", |b| {
        b.iter(|| {
            let mut fusion = match Fusion::new(FusionConfig::default(), NearestPointRegistrar::default()) {
                Ok(f) => f,
                Err(e) => panic!("{e}"),
            };
            let _ = fusion.fuse(0, 0, &Extraction::Usable(clear.clone()));
            fusion.fuse(1, 100_000_000, black_box(&partial))
        })
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
