#![allow(clippy::unwrap_used, clippy::panic)]
mod common;

use common::*;
use shapeservo_edge_camera::{ExtractedShape, ExtractionConfig, Extraction, Extractor, ShapeSpec, StartAnchor};

fn run(shape: ShapeSpec, scene: &Scene) -> ExtractedShape {
    let mut ex = Extractor::new(ExtractionConfig { shape, ..ExtractionConfig::default() }).unwrap();
    match ex.extract(&scene.frame(0)).unwrap() {
        Extraction::Usable(s) => s,
        Extraction::Unusable(u) => panic!("unusable: {u:?}"),
    }
}

fn ring_scene(with_marker: bool) -> Scene {
    let mut s = Scene::new();
    s.ring((320.0, 240.0), 70.0, 100.0, RED, object_depth);
    if with_marker {
        // The gripper holds the loop at its top.
        s.disc((320.0, 132.0), 8.0, GREEN, 0.78);
    }
    s
}

/// Signed area of the pixel polygon; positive is clockwise on screen (y down).
fn signed_area(pixels: &[[f64; 2]]) -> f64 {
    let n = pixels.len();
    (0..n).map(|i| {
        let (a, b) = (pixels[i], pixels[(i + 1) % n]);
        a[0] * b[1] - b[0] * a[1]
    }).sum::<f64>() / 2.0
}

#[test]
fn loop_contour_is_clockwise_from_the_marker() {
    let shape = run(ShapeSpec::Contour { num_points: 64 }, &ring_scene(true));
    assert_eq!(shape.points.len(), 64);
    assert!(shape.is_fully_visible(), "{:?}", shape.occlusion);
    assert!(matches!(shape.start, StartAnchor::Marker { .. }));
    // Starts at the top, next to the marker.
    assert!((shape.pixels[0][0] - 320.0).abs() < 6.0 && shape.pixels[0][1] < 145.0, "{:?}", shape.pixels[0]);
    assert!(signed_area(&shape.pixels) > 0.0, "not clockwise");
    // On the outer circle: radius 100 px at 0.8 m.
    for (p, px) in shape.points.iter().zip(&shape.pixels) {
        let r = ((px[0] - 320.0).powi(2) + (px[1] - 240.0).powi(2)).sqrt();
        assert!((r - 100.0).abs() < 3.0, "pixel radius {r}");
        assert!((p.z - object_depth(px[0], px[1])).abs() < 0.003, "depth {}", p.z);
    }
    let gaps: Vec<f64> = (0..64).map(|i| (shape.points[(i + 1) % 64] - shape.points[i]).norm()).collect();
    let mean = gaps.iter().sum::<f64>() / 64.0;
    assert!(gaps.iter().all(|g| (g - mean).abs() < 0.1 * mean), "{gaps:?}");
}

/// Angle of a pixel about the ring's centre, radians.
fn angle(px: [f64; 2]) -> f64 {
    (px[1] - 240.0).atan2(px[0] - 320.0)
}

#[test]
fn a_loop_cut_by_the_gripper_marker_is_traced_once_around() {
    let shape = run(ShapeSpec::Contour { num_points: 64 }, &pinched_ring_scene());
    assert!(shape.is_fully_visible(), "{:?}", shape.occlusion);
    assert!(matches!(shape.start, StartAnchor::Marker { .. }));
    assert!((shape.pixels[0][0] - 320.0).abs() < 6.0 && shape.pixels[0][1] < 145.0, "{:?}", shape.pixels[0]);
    // Every step turns the same way, by about 360°/64: one revolution, not
    // out along the outside and back along the inside.
    let step = 2.0 * std::f64::consts::PI / 64.0;
    let mut total = 0.0;
    for i in 0..64 {
        let mut d = angle(shape.pixels[(i + 1) % 64]) - angle(shape.pixels[i]);
        d = (d + 3.0 * std::f64::consts::PI).rem_euclid(2.0 * std::f64::consts::PI) - std::f64::consts::PI;
        assert!(d > 0.3 * step && d < 2.0 * step, "step {i}: {:.1}°", d.to_degrees());
        total += d;
    }
    assert!((total - 2.0 * std::f64::consts::PI).abs() < 1e-6, "winds {:.1}°", total.to_degrees());
    // On the outer circle, the part under the marker too: the marker bridges
    // the cut and adds no bulge of its own.
    for (p, px) in shape.points.iter().zip(&shape.pixels) {
        let r = ((px[0] - 320.0).powi(2) + (px[1] - 240.0).powi(2)).sqrt();
        assert!((r - 100.0).abs() < 3.0, "pixel radius {r} at {px:?}");
        assert!((p.z - object_depth(px[0], px[1])).abs() < 0.003, "depth {} at {px:?}", p.z);
    }
}

#[test]
fn contour_without_marker_starts_top_left_and_keeps_direction() {
    let shape = run(ShapeSpec::Contour { num_points: 32 }, &ring_scene(false));
    assert_eq!(shape.start, StartAnchor::Fallback);
    assert!(shape.pixels[0][1] < 145.0, "{:?}", shape.pixels[0]);
    assert!(signed_area(&shape.pixels) > 0.0);
}

#[test]
fn occluded_contour_marks_the_occluder_edge_hidden() {
    let mut scene = ring_scene(true);
    scene.rect(380, 180, 460, 300, BROWN, 0.6);
    let shape = run(ShapeSpec::Contour { num_points: 64 }, &scene);
    assert!(!shape.is_fully_visible());
    let hidden: Vec<usize> = (0..64).filter(|&i| !shape.visible[i]).collect();
    assert!(!hidden.is_empty());
    for &i in &hidden {
        assert!(shape.pixels[i][0] > 370.0, "hidden point {i} at {:?}", shape.pixels[i]);
    }
    // The far side is still seen.
    assert!((0..64).filter(|&i| shape.pixels[i][0] < 300.0).all(|i| shape.visible[i]));
}

fn sheet_corners() -> [(f64, f64); 4] {
    [(200.0, 150.0), (460.0, 160.0), (450.0, 350.0), (210.0, 340.0)]
}

#[test]
fn surface_grid_is_top_to_bottom_left_to_right() {
    let mut scene = Scene::new();
    scene.quad(sheet_corners(), RED, object_depth);
    let (rows, cols) = (4, 8);
    let shape = run(ShapeSpec::Surface { rows, cols }, &scene);
    assert_eq!(shape.points.len(), rows * cols);
    assert!(shape.is_fully_visible(), "{:?}", shape.occlusion);
    for r in 0..rows {
        for c in 1..cols {
            assert!(shape.pixels[r * cols + c][0] > shape.pixels[r * cols + c - 1][0]);
        }
        if r > 0 {
            assert!(shape.pixels[r * cols][1] > shape.pixels[(r - 1) * cols][1]);
        }
    }
    // First row on the top edge, last on the bottom edge.
    assert!(shape.pixels[0][1] < 165.0 && shape.pixels[rows * cols - 1][1] > 335.0);
    for (p, px) in shape.points.iter().zip(&shape.pixels) {
        assert!((p.z - object_depth(px[0], px[1])).abs() < 0.003);
    }
}

/// The gripper's marker lying on the sheet hides the grasp, not the sheet: the grid points
/// under it count as seen, with depth interpolated along their row from the sheet beside.
#[test]
fn the_gripper_marker_on_a_sheet_does_not_hide_grid_points() {
    let mut scene = Scene::new();
    scene.quad(sheet_corners(), RED, object_depth);
    let (rows, cols) = (4, 8);
    let clear = run(ShapeSpec::Surface { rows, cols }, &scene);
    // A marker disc a little in front of the sheet, over one of the grid points.
    let under = clear.pixels[cols + 3];
    scene.disc((under[0], under[1]), 14.0, GREEN, object_depth(under[0], under[1]) - 0.01);
    let shape = run(ShapeSpec::Surface { rows, cols }, &scene);
    assert!(shape.visible.iter().all(|v| *v), "{:?}", shape.visible);
    let (p, q) = (shape.points[cols + 3], clear.points[cols + 3]);
    assert!((p - q).norm() < 0.01, "the point under the marker is {} mm off", (p - q).norm() * 1e3);
}

#[test]
fn surface_under_occluder_marks_covered_cells() {
    let mut scene = Scene::new();
    scene.quad(sheet_corners(), RED, object_depth);
    scene.rect(300, 100, 360, 400, BROWN, 0.6);
    let (rows, cols) = (4, 8);
    let shape = run(ShapeSpec::Surface { rows, cols }, &scene);
    assert!(!shape.is_fully_visible());
    for (i, px) in shape.pixels.iter().enumerate() {
        let covered = (300.0..=360.0).contains(&px[0]);
        if covered {
            assert!(!shape.visible[i], "cell {i} at {px:?} should be hidden");
        }
        if px[0] < 290.0 || px[0] > 370.0 {
            assert!(shape.visible[i], "cell {i} at {px:?} should be visible");
        }
    }
}

/// The sheet sampled at the fixed sites of its frame: every site lies on the sheet's plane,
/// the sites are where the frame puts them whatever the silhouette, and those under an
/// occluder are hidden while the others stay seen.
/// The frame of the sheet of [`sheet_corners`], calibrated on 11 × 11 of its points, and an
/// extraction of a scene at its 4 × 8 sites.
fn sheet_at_sites() -> (shapeservo_shape::SurfaceFrame, impl Fn(&Scene) -> ExtractedShape) {
    let corners: Vec<_> = sheet_corners().iter().map(|c| deproject(*c)).collect();
    let dense: Vec<_> = (0..=10)
        .flat_map(|i| (0..=10).map(move |j| (i as f64 / 10.0, j as f64 / 10.0)))
        .map(|(a, b)| {
            let top = corners[0] + (corners[1] - corners[0]) * a;
            let bottom = corners[3] + (corners[2] - corners[3]) * a;
            top + (bottom - top) * b
        })
        .collect();
    let frame = shapeservo_shape::SurfaceFrame::calibrate(&dense).unwrap();
    let extract = move |scene: &Scene| {
        let mut ex = Extractor::new(ExtractionConfig { shape: ShapeSpec::Surface { rows: 4, cols: 8 }, ..ExtractionConfig::default() }).unwrap();
        ex.set_surface_frame(Some(frame));
        match ex.extract(&scene.frame(0)).unwrap() {
            Extraction::Usable(s) => s,
            Extraction::Unusable(u) => panic!("unusable: {u:?}"),
        }
    };
    (frame, extract)
}

#[test]
fn a_sheet_frame_samples_the_sheet_at_fixed_sites_and_hides_those_under_an_occluder() {
    let (frame, extract) = sheet_at_sites();
    let (rows, cols) = (4, 8);
    let mut scene = Scene::new();
    scene.quad(sheet_corners(), RED, object_depth);
    let clear = extract(&scene);
    assert!(clear.is_fully_visible());
    let sites = frame.sites(rows, cols);
    for (p, site) in clear.points.iter().zip(&sites) {
        let local = frame.to_local(p);
        assert!((local.x - site.x).abs() < 1e-9 && (local.y - site.y).abs() < 1e-9);
        assert!(local.z.abs() < 2e-3, "{} mm off the plane", local.z * 1e3);
    }
    scene.rect(300, 100, 360, 400, BROWN, 0.6);
    let covered = extract(&scene);
    let hidden: Vec<_> = (0..sites.len()).filter(|&i| !covered.visible[i]).collect();
    assert!(!hidden.is_empty(), "no site under the occluder was hidden");
    for (i, px) in covered.pixels.iter().enumerate() {
        if (300.0..=360.0).contains(&px[0]) {
            assert!(!covered.visible[i], "site {i} at {px:?} is under the occluder");
        }
        if px[0] < 270.0 || px[0] > 390.0 {
            assert!(covered.visible[i], "site {i} at {px:?} is clear of the occluder");
        }
        if covered.visible[i] {
            assert!((covered.points[i] - clear.points[i]).norm() < 2e-3, "site {i} moved");
        }
    }
    assert_eq!(covered.start, shapeservo_edge_camera::StartAnchor::Sites);

    // Registered to a prior 3 mm off within the sheet's plane, the seen sites are taken as
    // measured and the hidden ones keep the prior. Snapped to the nearest seen pixel
    // instead, as a surface without fixed sites is, the seen sites would stay near the
    // prior, 3 mm from where they were measured.
    use shapeservo_edge_camera::{NearestPointRegistrar, Registrar};
    let along = frame.to_camera(&nalgebra::Point3::new(0.003, 0.0, 0.0)) - frame.to_camera(&nalgebra::Point3::origin());
    let prior: Vec<_> = clear.points.iter().map(|p| p + along).collect();
    let registrar = NearestPointRegistrar::default();
    let input = covered.registration_input();
    assert!(input.fixed_sites);
    let r = registrar.register_prediction(&input, &prior).unwrap();
    assert_eq!(r.visible, covered.visible);
    for i in 0..sites.len() {
        let want = if covered.visible[i] { covered.points[i] } else { prior[i] };
        assert!((r.points[i] - want).norm() < 1e-12, "site {i}");
    }
    let snapped = registrar.register_prediction(&shapeservo_edge_camera::RegistrationInput { fixed_sites: false, ..input }, &prior).unwrap();
    let moved: Vec<f64> = (0..sites.len()).filter(|&i| snapped.visible[i] && covered.visible[i]).map(|i| (snapped.points[i] - covered.points[i]).norm()).collect();
    let mean = moved.iter().sum::<f64>() / moved.len() as f64;
    assert!(mean > 2e-3, "snapped sites {:.2} mm from where they were measured", mean * 1e3);
}

/// An occluder more than half a site spacing from a site may still cover much of the
/// support its plane is fitted to, where the sheet's own edge has cut it already: the site
/// is hidden once the occluder covers more than the camera edge's share of the support's
/// weight, and stays seen when the occluder only grazes the support's rim.
#[test]
fn a_site_whose_support_an_occluder_mostly_covers_is_hidden() {
    let (_, extract) = sheet_at_sites();
    let mut scene = Scene::new();
    scene.quad(sheet_corners(), RED, object_depth);
    let clear = extract(&scene);
    // The corner site of row 0, seen on one quarter of its support, and the site spacing
    // in pixels: the larger of the two, as the camera edge takes it (across the rows here).
    let site = 0;
    let spacing = (clear.pixels[site + 8][1] - clear.pixels[site][1]).abs().max(clear.pixels[site + 1][0] - clear.pixels[site][0]);
    let x = clear.pixels[site][0];
    let mut grazing = Scene::new();
    grazing.quad(sheet_corners(), RED, object_depth);
    grazing.rect((x + 1.35 * spacing) as i64, 100, (x + 1.5 * spacing) as i64, 400, BROWN, 0.6);
    let grazed = extract(&grazing);
    assert!(grazed.visible[site], "an occluder at the rim of site {site}'s support hid it");
    scene.rect((x + 0.7 * spacing) as i64, 100, (x + 2.0 * spacing) as i64, 400, BROWN, 0.6);
    let covered = extract(&scene);
    assert!(!covered.visible[site], "site {site}, its support covered from 0.7 spacings out, is seen");
    assert!(!covered.self_occluded[site], "site {site} is hidden by an occluder, not by the gripper");
    // The far side is still seen.
    assert!((0..4).all(|row| covered.visible[8 * row + 7]), "sites beyond the support were hidden");
}

/// An occluder over one end of the sheet leaves the seen sheet's box short of the sites
/// there; they are hidden all the same, not extended from the seen part as if seen.
#[test]
fn sites_under_an_occluder_past_the_seen_sheet_are_hidden() {
    let (_, extract) = sheet_at_sites();
    let mut scene = Scene::new();
    scene.quad(sheet_corners(), RED, object_depth);
    scene.rect(334, 100, 470, 400, BROWN, 0.6);
    let covered = extract(&scene);
    for (i, px) in covered.pixels.iter().enumerate() {
        if px[0] > 334.0 {
            assert!(!covered.visible[i], "site {i} at {px:?} is under the occluder");
        }
    }
    assert!(covered.visible[0] && covered.visible[8], "sites far from the occluder were hidden");
}

/// The robot's own gripper over a corner of the sheet (its marker, and the dark wrist above
/// it that only its depth marks as an occluder) hides sites that are self-occluded: nothing
/// else covers them, and they may be interpolated from their seen neighbours. A coloured
/// occluder hides the sites under it and those within half a site spacing of it, where it
/// would cut the plane fitted at the site, and none of those are self-occluded.
#[test]
fn sites_the_gripper_hides_are_self_occluded_and_those_an_occluder_hides_are_not() {
    const WRIST: [u8; 3] = [70, 70, 75];
    let (_, extract) = sheet_at_sites();
    let mut scene = Scene::new();
    scene.quad(sheet_corners(), RED, object_depth);
    let clear = extract(&scene);
    assert!(clear.self_occluded.iter().all(|s| !s));
    let grasp = clear.pixels[0];
    let (gx, gy) = (grasp[0].round() as i64, grasp[1].round() as i64);
    // The wrist, 45 px long, in front of the sheet.
    scene.rect(gx - 14, gy - 45, gx + 14, gy, WRIST, 0.55);
    scene.disc((grasp[0], grasp[1]), 16.0, GREEN, object_depth(grasp[0], grasp[1]) - 0.02);
    let gripped = extract(&scene);
    let by_gripper: Vec<usize> = (0..32).filter(|&i| !gripped.visible[i]).collect();
    assert!(!by_gripper.is_empty(), "the gripper hid no site");
    for &i in &by_gripper {
        assert!(gripped.self_occluded[i], "site {i} at {:?}, hidden by the gripper alone, is not self-occluded", gripped.pixels[i]);
        let d = ((gripped.pixels[i][0] - grasp[0]).powi(2) + (gripped.pixels[i][1] - grasp[1]).powi(2)).sqrt();
        assert!(d < 60.0, "site {i} is {d:.0} px from the grasp");
    }

    scene.rect(380, 100, 420, 400, BROWN, 0.6);
    let covered = extract(&scene);
    let spacing = clear.pixels[1][0] - clear.pixels[0][0];
    for i in 0..32 {
        let x = covered.pixels[i][0];
        if (380.0 - 0.4 * spacing..=420.0 + 0.4 * spacing).contains(&x) {
            assert!(!covered.visible[i], "site {i} at {:?} is within half a spacing of the occluder", covered.pixels[i]);
            assert!(!covered.self_occluded[i], "site {i} at {:?} is hidden by the occluder", covered.pixels[i]);
        }
        if covered.visible[i] {
            assert!(!covered.self_occluded[i]);
        }
    }
    for &i in &by_gripper {
        assert!(covered.self_occluded[i], "site {i} by the gripper lost its flag to an occluder far from it");
    }

    // A coloured occluder touching the marker in the image stays an occluder: the sites
    // under it are not taken for the gripper's.
    let mut touching = Scene::new();
    touching.quad(sheet_corners(), RED, object_depth);
    touching.rect(gx - 14, gy - 45, gx + 14, gy, WRIST, 0.55);
    touching.rect(gx + 10, gy - 30, gx + 90, gy + 10, BROWN, 0.6);
    touching.disc((grasp[0], grasp[1]), 16.0, GREEN, object_depth(grasp[0], grasp[1]) - 0.02);
    let shape = extract(&touching);
    let under: Vec<usize> = (0..32)
        .filter(|&i| {
            let [x, y] = shape.pixels[i];
            (gx as f64 + 20.0..=gx as f64 + 80.0).contains(&x) && (gy as f64 - 25.0..=gy as f64 + 5.0).contains(&y)
        })
        .collect();
    assert!(!under.is_empty(), "no site lies under the occluder");
    for i in under {
        assert!(!shape.visible[i] && !shape.self_occluded[i], "site {i} at {:?}, under an occluder touching the marker", shape.pixels[i]);
    }
}
