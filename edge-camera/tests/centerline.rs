#![allow(clippy::unwrap_used, clippy::panic)]
mod common;

use common::*;
use shapeservo_edge_camera::{ExtractionConfig, Extraction, Extractor, ShapeSpec, StartAnchor, Unusable};

fn extractor(n: usize) -> Extractor {
    Extractor::new(ExtractionConfig { shape: ShapeSpec::Centerline { num_points: n }, ..ExtractionConfig::default() }).unwrap()
}

fn usable(e: Extraction) -> shapeservo_edge_camera::ExtractedShape {
    match e {
        Extraction::Usable(s) => s,
        Extraction::Unusable(u) => panic!("unusable: {u:?}"),
    }
}

#[test]
fn cable_gives_n_ordered_equidistant_points_from_the_gripper() {
    let frame = cable_scene().frame(0);
    let shape = usable(extractor(64).extract(&frame).unwrap());
    assert_eq!(shape.points.len(), 64);
    assert_eq!(shape.visible.len(), 64);
    assert!(shape.is_fully_visible(), "{:?}", shape.occlusion);
    assert!(matches!(shape.start, StartAnchor::Marker { .. }));
    // Starts at the gripper (left) end.
    assert!(shape.pixels[0][0] < 110.0, "start pixel {:?}", shape.pixels[0]);
    assert!(shape.pixels[63][0] > 530.0, "end pixel {:?}", shape.pixels[63]);
    let truth = truth_resampled(&cable_points(), 64, false);
    let max = max_error(&shape.points, &truth);
    eprintln!("basic max error {max} mean {}", mean_error(&shape.points, &truth));
    assert!(max < 0.004, "max error {max} m");
    // Equidistant in 3D.
    let gaps: Vec<f64> = shape.points.windows(2).map(|w| (w[1] - w[0]).norm()).collect();
    let mean = gaps.iter().sum::<f64>() / gaps.len() as f64;
    assert!(gaps.iter().all(|g| (g - mean).abs() < 0.05 * mean), "gaps {gaps:?}");
}

#[test]
fn marker_on_the_right_reverses_the_order() {
    let mut scene = Scene::new();
    scene.polyline(&cable_points(), 6.0, RED, object_depth);
    scene.disc((552.0, 240.0), 9.0, GREEN, 0.78);
    let shape = usable(extractor(32).extract(&scene.frame(0)).unwrap());
    assert!(shape.pixels[0][0] > 530.0, "start {:?}", shape.pixels[0]);
    assert!(shape.pixels[31][0] < 110.0);
}

#[test]
fn cable_with_a_gap_is_one_ordered_path() {
    let mut scene = cable_scene();
    // Erase a piece of the cable (a specular highlight, nothing in front).
    for y in 0..H as i64 {
        for x in 300..330 {
            let i = (y as u32 * W + x as u32) as usize;
            if scene.rgb[3 * i] == RED[0] && scene.rgb[3 * i + 1] == RED[1] {
                scene.set(x, y, BACKGROUND, 1.0);
            }
        }
    }
    let shape = usable(extractor(64).extract(&scene.frame(0)).unwrap());
    assert_eq!(shape.occlusion.bridged_gaps, 1);
    assert_eq!(shape.occlusion.hidden_gaps, 0);
    assert_eq!(shape.occlusion.dropped_fragments, 0);
    // Monotone along x: one path, in order, no jump back.
    for w in shape.pixels.windows(2) {
        assert!(w[1][0] > w[0][0] - 1.0, "order broke at {:?}", w);
    }
    let truth = truth_resampled(&cable_points(), 64, false);
    assert!(max_error(&shape.points, &truth) < 0.01);
}

#[test]
fn occluder_over_the_middle_marks_points_hidden() {
    let mut scene = cable_scene();
    scene.rect(280, 100, 350, 400, BROWN, 0.6);
    let shape = usable(extractor(64).extract(&scene.frame(0)).unwrap());
    assert_eq!(shape.points.len(), 64);
    assert_eq!(shape.occlusion.hidden_gaps, 1);
    assert!(!shape.is_fully_visible());
    let hidden: Vec<usize> = (0..64).filter(|&i| !shape.visible[i]).collect();
    eprintln!("hidden {hidden:?}");
    assert!(!hidden.is_empty());
    // Hidden points are one run, and their pixels lie over the occluder.
    assert_eq!(hidden.last().unwrap() - hidden.first().unwrap() + 1, hidden.len(), "{hidden:?}");
    for &i in &hidden {
        let x = shape.pixels[i][0];
        assert!((270.0..=360.0).contains(&x), "hidden point {i} at x = {x}");
    }
    for i in 0..64 {
        if shape.visible[i] {
            let x = shape.pixels[i][0];
            assert!(!(285.0..=345.0).contains(&x), "visible point {i} at x = {x}");
        }
    }
    // Two seen runs, one each side of the occluder.
    assert_eq!(shape.observed.len(), 2);
    assert!(shape.observed.iter().all(|run| run.points.len() > 50));
    assert!(!shape.observed[0].cut_at_start && shape.observed[0].cut_at_end);
    assert!(shape.observed[1].cut_at_start && !shape.observed[1].cut_at_end);
}

#[test]
fn spur_does_not_change_the_path() {
    let mut scene = cable_scene();
    // A short branch sticking out of the cable.
    scene.polyline(&[(320.0, 240.0), (320.0, 200.0)], 4.0, RED, object_depth);
    let shape = usable(extractor(64).extract(&scene.frame(0)).unwrap());
    let truth = truth_resampled(&cable_points(), 64, false);
    let max = max_error(&shape.points, &truth);
    assert!(max < 0.008, "max error {max} m");
}

#[test]
fn hole_in_depth_is_bridged_by_the_median_window() {
    let mut scene = cable_scene();
    let mut frame = scene.frame(0);
    // Drop depth on every third pixel and on a whole block of the cable.
    for (i, d) in frame.depth_mm.iter_mut().enumerate() {
        let (x, y) = (i as u32 % W, i as u32 / W);
        if i % 3 == 0 || ((200..204).contains(&x) && y < H) {
            *d = 0;
        }
    }
    scene.rgb.clear();
    let shape = usable(extractor(64).extract(&frame).unwrap());
    let truth = truth_resampled(&cable_points(), 64, false);
    assert!(max_error(&shape.points, &truth) < 0.006);
    assert!(shape.points.iter().all(|p| p.coords.iter().all(|c| c.is_finite())));
}

#[test]
fn empty_scene_is_absent_and_covered_scene_is_hidden() {
    let scene = Scene::new();
    let e = extractor(64).extract(&scene.frame(0)).unwrap();
    assert!(matches!(e, Extraction::Unusable(Unusable::Absent { .. })), "{e:?}");

    let mut scene = cable_scene();
    scene.rect(60, 100, 580, 400, BROWN, 0.6);
    let e = extractor(64).extract(&scene.frame(0)).unwrap();
    assert!(matches!(e, Extraction::Unusable(Unusable::Hidden { .. })), "{e:?}");
}

#[test]
fn tiny_mask_is_unusable() {
    let mut scene = Scene::new();
    scene.polyline(&[(300.0, 240.0), (315.0, 240.0)], 3.0, RED, object_depth);
    let e = extractor(64).extract(&scene.frame(0)).unwrap();
    assert!(matches!(e, Extraction::Unusable(Unusable::Absent { .. })), "{e:?}");
}

#[test]
fn mostly_hidden_cable_is_too_occluded() {
    let mut scene = cable_scene();
    scene.rect(150, 60, 600, 420, BROWN, 0.6);
    let e = extractor(64).extract(&scene.frame(0)).unwrap();
    match e {
        Extraction::Unusable(Unusable::TooOccluded { .. }) => {}
        Extraction::Usable(s) => {
            // The visible piece is short: its end must be flagged as cut off.
            assert!(s.occlusion.hidden_end, "{:?}", s.occlusion);
        }
        other => panic!("{other:?}"),
    }
}

#[test]
fn uncoloured_occluder_is_found_by_depth_and_a_table_in_front_is_not() {
    let mut scene = cable_scene();
    // A grey board, as grey as the background, 20 cm in front of the cable.
    scene.rect(280, 100, 350, 400, BACKGROUND, 0.6);
    let shape = usable(extractor(64).extract(&scene.frame(0)).unwrap());
    assert_eq!(shape.occlusion.hidden_gaps, 1, "{:?}", shape.occlusion);
    assert!(shape.visible.iter().any(|v| !v));
    // Without the depth rule the same gap is only a bridged gap.
    let mut ex = Extractor::new(ExtractionConfig {
        shape: ShapeSpec::Centerline { num_points: 64 },
        occluder: shapeservo_edge_camera::OccluderConfig { min_depth_step_m: None, ..Default::default() },
        ..ExtractionConfig::default()
    })
    .unwrap();
    let shape = usable(ex.extract(&scene.frame(0)).unwrap());
    assert_eq!((shape.occlusion.bridged_gaps, shape.occlusion.hidden_gaps), (1, 0));

    // A surface far nearer than the cable's median but not next to it (a table
    // edge at the bottom of the image) is no occluder.
    let mut scene = cable_scene();
    scene.rect(0, 400, 639, 479, BACKGROUND, 0.5);
    let shape = usable(extractor(64).extract(&scene.frame(0)).unwrap());
    assert_eq!(shape.occlusion.occluder_px, 0);
    assert!(shape.is_fully_visible());
}
