//! Camera: depth round trip within the noise model, colours, occlusion ground
//! truth, edge holes, determinism and rendering from a snapshot.

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use nalgebra::{Point3, Vector3};
use shapeservo_sim::{
    Camera, ObjectKind, ObjectParams, OccluderSchedule, OccluderState, RenderedFrame, Scenario, World,
    WorldSnapshot, label, OBJECT_RGB, OCCLUDER_RGB,
};

fn small_sheet() -> Scenario {
    let mut s = Scenario::default_for(ObjectKind::Sheet);
    if let ObjectParams::Sheet(p) = &mut s.object {
        p.rows = 12;
        p.cols = 12;
    }
    s
}

/// Deprojected depth at each visible ground-truth pixel vs the ground-truth point.
fn round_trip_errors(frame: &RenderedFrame) -> Vec<(f64, f64)> {
    let k = frame.intrinsics;
    let mut out = Vec::new();
    for ((p, px), vis) in frame.gt_points_camera.iter().zip(&frame.gt_pixels).zip(&frame.gt_visible) {
        if !vis {
            continue;
        }
        let Some(idx) = k.pixel_index(px) else { continue };
        // A rim point may be seen only through a neighbouring pixel.
        if frame.labels[idx] != label::OBJECT {
            continue;
        }
        let d = frame.depth_mm[idx];
        if d == 0 {
            continue;
        }
        let q = k.deproject(px.x, px.y, f64::from(d) / 1000.0);
        out.push(((q - p).norm(), p.z));
    }
    out
}

#[test]
fn depth_round_trip_recovers_sheet_points_within_the_noise_model() {
    let s = small_sheet();
    let mut w = World::new(&s).unwrap();
    w.step(Vector3::new(-0.01, 0.0, 0.01), 0.1).unwrap();
    let cam = Camera::new(&s).unwrap();
    let frame = cam.render(&w, &OccluderState::absent()).unwrap();
    let visible = frame.gt_visible.iter().filter(|v| **v).count();
    let errors = round_trip_errors(&frame);
    assert!(errors.len() * 10 >= visible * 7, "{} of {visible} visible points have depth", errors.len());
    assert!(visible >= 32, "only {visible} visible");
    for (e, z) in errors {
        // 4σ of the noise, 0.5 mm quantisation, and up to half a pixel of
        // surface slope between the point and the pixel centre.
        let bound = 4.0 * cam.noise().sigma_m(z, cam.intrinsics().fx) + 0.5e-3 + 4.5e-3;
        assert!(e < bound, "round-trip error {e} m at z = {z} m (bound {bound})");
    }

    // Without noise the error is only quantisation and sub-pixel slope.
    let mut quiet = s.clone();
    quiet.camera.noise.floor_m = 0.0;
    quiet.camera.noise.subpixel_rms_px = 0.0;
    let cam = Camera::new(&quiet).unwrap();
    let frame = cam.render(&w, &OccluderState::absent()).unwrap();
    let errors = round_trip_errors(&frame);
    let worst = errors.iter().map(|e| e.0).fold(0.0, f64::max);
    // Worst case: a steep part of the sheet, where half a pixel of lateral
    // offset changes the depth by a few millimetres.
    assert!(worst < 5e-3, "noise-free round trip error {worst}");
    let mean = errors.iter().map(|e| e.0).sum::<f64>() / errors.len() as f64;
    assert!(mean < 1.0e-3, "noise-free mean error {mean}");
}

#[test]
fn cable_surface_is_one_radius_in_front_of_its_centerline() {
    let s = Scenario::default_for(ObjectKind::Cable);
    let w = World::new(&s).unwrap();
    let cam = Camera::new(&s).unwrap();
    let frame = cam.render(&w, &OccluderState::absent()).unwrap();
    let ObjectParams::Cable(c) = &s.object else { unreachable!() };
    let errors = round_trip_errors(&frame);
    assert!(errors.len() > 50);
    for (e, z) in errors {
        let bound = c.radius_m + 4.0 * cam.noise().sigma_m(z, cam.intrinsics().fx) + 1e-3;
        assert!(e < bound, "{e} > {bound}");
    }
}

fn count_colour(frame: &RenderedFrame, lab: u8) -> usize {
    frame.labels.iter().filter(|l| **l == lab).count()
}

/// Hue in degrees of an RGB8 pixel.
fn hue(rgb: &[u8]) -> f64 {
    let (r, g, b) = (f64::from(rgb[0]), f64::from(rgb[1]), f64::from(rgb[2]));
    let max = r.max(g).max(b);
    let min = r.min(g).min(b);
    let d = max - min;
    if d == 0.0 {
        return 0.0;
    }
    let h = if max == r { ((g - b) / d).rem_euclid(6.0) } else if max == g { (b - r) / d + 2.0 } else { (r - g) / d + 4.0 };
    60.0 * h
}

#[test]
fn object_marker_and_cardboard_have_their_documented_colours() {
    let s = Scenario::default_for(ObjectKind::Cable);
    let w = World::new(&s).unwrap();
    let cam = Camera::new(&s).unwrap();
    let eye = cam.extrinsics().optical_center_world();
    let mid = w.object_points(64).unwrap()[32];
    let occ = OccluderState::facing(mid + (eye - mid) * 0.5, &eye, 0.1, 0.1);
    let frame = cam.render(&w, &occ).unwrap();
    assert!(count_colour(&frame, label::OBJECT) > 1000);
    assert!(count_colour(&frame, label::GRIPPER) > 200);
    assert!(count_colour(&frame, label::OCCLUDER) > 5000);
    let object_hue = hue(&OBJECT_RGB);
    let card_hue = hue(&OCCLUDER_RGB);
    let mut green = 0;
    for (i, l) in frame.labels.iter().enumerate() {
        let px = &frame.rgb[3 * i..3 * i + 3];
        match *l {
            label::OBJECT => assert!((hue(px) - object_hue).abs() < 4.0, "object pixel {px:?}"),
            label::OCCLUDER => assert!((hue(px) - card_hue).abs() < 4.0, "cardboard pixel {px:?}"),
            label::GRIPPER if (hue(px) - 128.0).abs() < 6.0 => green += 1,
            _ => {}
        }
    }
    assert!(green > 100, "green marker pixels: {green}");
}

#[test]
fn occluder_hides_exactly_the_points_behind_it() {
    let s = Scenario::default_for(ObjectKind::Cable);
    let mut w = World::new(&s).unwrap();
    let cam = Camera::new(&s).unwrap();
    let eye = cam.extrinsics().optical_center_world();
    let n = s.sample_points;
    let pts = w.object_points(n).unwrap();
    let clear = cam.render(&w, &OccluderState::absent()).unwrap();
    let mid = pts[n / 2];
    let occ = OccluderState::facing(mid + (eye - mid) * 0.5, &eye, 0.08, 0.12);
    w.set_occluder_state(occ.clone());
    let hidden = w.occluded(&pts);
    let frame = cam.render(&w, &occ).unwrap();
    let n_hidden = hidden.iter().filter(|h| **h).count();
    assert!(n_hidden > 5 && n_hidden < n - 5, "{n_hidden} hidden");
    let ObjectParams::Cable(c) = &s.object else { unreachable!() };
    for i in 0..n {
        if hidden[i] {
            assert!(!frame.gt_visible[i], "point {i} is behind the cardboard but marked visible");
        } else if clear.gt_visible[i] {
            // Points whose tube surface straddles the cardboard edge may be
            // hidden by the cardboard in front of them; skip within one radius.
            let near_edge = [-1.0, 1.0].iter().any(|s| {
                let q = pts[i] + Vector3::new(0.0, 0.0, s * (c.radius_m + 0.005));
                let r = pts[i] + Vector3::new(s * (c.radius_m + 0.005), 0.0, 0.0);
                occ.hides(&eye, &q) || occ.hides(&eye, &r)
            });
            if !near_edge {
                assert!(frame.gt_visible[i], "point {i} is not behind the cardboard but marked hidden");
            }
        }
    }
    // Pixels of hidden points show cardboard.
    for i in (0..n).filter(|i| hidden[*i]) {
        let idx = frame.intrinsics.pixel_index(&frame.gt_pixels[i]).unwrap();
        assert_eq!(frame.labels[idx], label::OCCLUDER);
    }
}

#[test]
fn depth_has_holes_at_object_edges_only() {
    let s = Scenario::default_for(ObjectKind::Loop);
    let w = World::new(&s).unwrap();
    let cam = Camera::new(&s).unwrap();
    let frame = cam.render(&w, &OccluderState::absent()).unwrap();
    let width = frame.width as usize;
    let mut holes_next_to_object = 0;
    let mut interior_holes = 0;
    for v in 1..frame.height as usize - 1 {
        for u in 1..width - 1 {
            let i = v * width + u;
            let around = [i - 1, i + 1, i - width, i + width];
            let all_same = around.iter().all(|j| frame.labels[*j] == frame.labels[i]);
            if frame.depth_mm[i] == 0 {
                if around.iter().any(|j| frame.labels[*j] == label::OBJECT) && frame.labels[i] != label::OBJECT {
                    holes_next_to_object += 1;
                }
                if all_same && frame.labels[i] == label::OBJECT {
                    interior_holes += 1;
                }
            }
        }
    }
    assert!(holes_next_to_object > 100, "{holes_next_to_object}");
    assert_eq!(interior_holes, 0);
}

#[test]
fn same_scenario_and_seed_give_identical_frames_and_states() {
    let mut s = Scenario::default_for(ObjectKind::Cable);
    s.occluder.schedule = OccluderSchedule::RandomWalk {
        seed: 42,
        start_m: [0.5, -0.3, 0.36],
        step_std_m: 0.01,
        interval_s: 0.5,
        min_m: [0.3, -0.32, 0.3],
        max_m: [0.7, -0.25, 0.45],
    };
    let run = |s: &Scenario| {
        let mut w = World::new(s).unwrap();
        let cam = Camera::new(s).unwrap();
        let mut frames = Vec::new();
        for k in 0..8 {
            w.step(Vector3::new(-0.01, 0.004 * (k as f64).sin(), 0.006), 0.1).unwrap();
            frames.push(cam.render(&w, w.occluder_state()).unwrap());
        }
        (w.node_positions(), w.occluder_state().clone(), frames)
    };
    let (a_nodes, a_occ, a_frames) = run(&s);
    let (b_nodes, b_occ, b_frames) = run(&s);
    assert_eq!(a_nodes, b_nodes);
    assert_eq!(a_occ, b_occ);
    assert!(a_occ.present);
    for (a, b) in a_frames.iter().zip(&b_frames) {
        assert_eq!(a.rgb, b.rgb);
        assert_eq!(a.depth_mm, b.depth_mm);
        assert_eq!(a.gt_visible, b.gt_visible);
    }
    // Consecutive frames have fresh noise; another seed gives other noise.
    assert_ne!(a_frames[0].depth_mm, a_frames[1].depth_mm);
    let mut other = s.clone();
    other.seed = 7;
    let (_, _, c_frames) = run(&other);
    assert_ne!(a_frames[7].depth_mm, c_frames[7].depth_mm);
    assert_eq!(a_frames[7].rgb, c_frames[7].rgb);
}

#[test]
fn snapshot_sent_as_json_renders_identically() {
    let s = Scenario::default_for(ObjectKind::Loop);
    let mut w = World::new(&s).unwrap();
    w.set_time(20.0).unwrap();
    w.step(Vector3::new(0.01, 0.0, -0.01), 0.1).unwrap();
    let cam = Camera::new(&s).unwrap();
    let local = cam.render(&w, w.occluder_state()).unwrap();
    let wire = serde_json::to_string(&w.snapshot()).unwrap();
    let snap: WorldSnapshot = serde_json::from_str(&wire).unwrap();
    // The far side builds its own camera from the same scenario JSON.
    let remote_cam = Camera::new(&Scenario::from_json_str(&s.to_json_string().unwrap()).unwrap()).unwrap();
    let remote = remote_cam.render_snapshot(&snap).unwrap();
    assert_eq!(local, remote);

    // A snapshot of another object is refused.
    let mut wrong = snap.clone();
    wrong.nodes_m.pop();
    assert!(remote_cam.render_snapshot(&wrong).is_err());
    let mut nan = snap;
    nan.nodes_m[3] = Point3::new(f64::NAN, 0.0, 0.0);
    assert!(remote_cam.render_snapshot(&nan).is_err());
}
