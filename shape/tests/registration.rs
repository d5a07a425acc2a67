//! Registration of partial observations to a prior, resampling and FPS through the public API.

#![allow(clippy::unwrap_used, clippy::needless_range_loop)]

use nalgebra::{Point3, Vector3};
use shapeservo_shape::{
    register_to_prior, shapes, Alignment, FitError, ObservedOrder, RegistrationParams,
};

fn cable() -> Vec<Point3<f64>> {
    shapes::cables(1, 64, 0.0, 4).unwrap().remove(0)
}

/// A dense, ordered view of the part of `shape` between indices `a` and `b`.
fn fragment(shape: &[Point3<f64>], a: usize, b: usize, offset: Vector3<f64>) -> Vec<Point3<f64>> {
    let mut out = Vec::new();
    for i in a..b {
        for k in 0..4 {
            let t = k as f64 / 4.0;
            out.push(shape[i] + (shape[i + 1] - shape[i]) * t + offset);
        }
    }
    out
}

#[test]
fn fully_visible_shape_is_returned_with_all_visible() {
    let c = cable();
    let params = RegistrationParams { gate_m: 0.01, observed_order: ObservedOrder::Open, ..Default::default() };
    let r = register_to_prior(&c, &c, &params).unwrap();
    assert_eq!(r.visible_count(), 64);
    assert!(shapeservo_shape::mean_distance(&r.fused, &c).unwrap() < 1e-12);
    assert!(r.translation.norm() < 1e-12);
}

#[test]
fn hidden_part_takes_the_aligned_prior_and_visible_part_the_observation() {
    let truth = cable();
    // The prior lags the truth by a 6 mm translation; the camera sees points 0..40 only.
    let lag = Vector3::new(0.006, -0.003, 0.002);
    let prior: Vec<_> = truth.iter().map(|p| p - lag).collect();
    let seen = fragment(&truth, 0, 40, Vector3::zeros());
    for order in [ObservedOrder::Open, ObservedOrder::Unordered] {
        let params = RegistrationParams { gate_m: 0.004, observed_order: order, ..Default::default() };
        let r = register_to_prior(&seen, &prior, &params).unwrap();
        assert!((r.translation - lag).norm() < 1e-3, "{order:?}: {:?}", r.translation);
        for i in 0..64 {
            if i <= 38 {
                assert!(r.visible[i], "{order:?}: point {i} should be visible");
            }
            if i >= 44 {
                assert!(!r.visible[i], "{order:?}: point {i} should be hidden");
            }
            // Visible or filled, the fused shape is close to the truth (the prior was only shifted).
            assert!((r.fused[i] - truth[i]).norm() < 2e-3, "{order:?}: point {i} off by {}", (r.fused[i] - truth[i]).norm());
        }
    }
}

#[test]
fn rigid_alignment_recovers_a_rotated_prior() {
    let truth = cable();
    let centroid = truth.iter().fold(Vector3::zeros(), |a, p| a + p.coords) / 64.0;
    let rot = nalgebra::Rotation3::from_euler_angles(0.0, 0.0, 0.03);
    let prior: Vec<_> = truth.iter().map(|p| Point3::from(rot * (p.coords - centroid) + centroid)).collect();
    let seen = fragment(&truth, 5, 50, Vector3::zeros());
    let params = RegistrationParams {
        gate_m: 0.004,
        alignment: Alignment::Rigid,
        observed_order: ObservedOrder::Open,
        max_iterations: 30,
        ..Default::default()
    };
    let r = register_to_prior(&seen, &prior, &params).unwrap();
    for i in 55..64 {
        assert!(!r.visible[i]);
        assert!((r.fused[i] - truth[i]).norm() < 2e-3, "hidden point {i} off by {}", (r.fused[i] - truth[i]).norm());
    }
}

#[test]
fn outlier_matches_that_break_the_ordering_are_rejected() {
    // A prior cable; the visible fragment covers 0..30, plus a stray observed blob placed right
    // on prior point 55 (a hand, another object) and listed first. Ordered matching keeps
    // point 55 hidden.
    let truth = cable();
    let mut seen = vec![truth[55]];
    seen.extend(fragment(&truth, 0, 30, Vector3::zeros()));
    let params = RegistrationParams { gate_m: 0.004, alignment: Alignment::None, observed_order: ObservedOrder::Open, ..Default::default() };
    let r = register_to_prior(&seen, &truth, &params).unwrap();
    assert!(r.visible[10] && r.visible[25]);
    assert!(!r.visible[55], "an out-of-order match must not count as visible");
    // Unordered matching cannot tell, and takes it.
    let params = RegistrationParams { observed_order: ObservedOrder::Unordered, ..params };
    assert!(register_to_prior(&seen, &truth, &params).unwrap().visible[55]);
}

#[test]
fn closed_contours_wrap_around() {
    let loop_ = shapes::contours(1, 64, 0.0, 3).unwrap().remove(0);
    // The camera's ordered contour starts half way round and covers 3/4 of the loop.
    let mut seen = fragment(&loop_, 32, 63, Vector3::zeros());
    seen.extend(fragment(&loop_, 0, 16, Vector3::zeros()));
    let params = RegistrationParams { gate_m: 0.004, observed_order: ObservedOrder::Closed, ..Default::default() };
    let r = register_to_prior(&seen, &loop_, &params).unwrap();
    for i in (0..=15).chain(32..=63) {
        assert!(r.visible[i], "point {i}");
    }
    for i in 18..=30 {
        assert!(!r.visible[i], "point {i}");
    }
}

#[test]
fn nothing_visible_and_bad_input() {
    let c = cable();
    let r = register_to_prior(&[], &c, &RegistrationParams::default()).unwrap();
    assert_eq!(r.visible_count(), 0);
    assert_eq!(r.fused, c);
    assert_eq!(r.rms_residual_m, 0.0);
    assert!(matches!(register_to_prior(&c, &[], &RegistrationParams::default()), Err(FitError::InvalidArgument(_))));
    let bad_gate = RegistrationParams { gate_m: 0.0, ..Default::default() };
    assert!(matches!(register_to_prior(&c, &c, &bad_gate), Err(FitError::InvalidArgument(_))));
    let mut nan = c.clone();
    nan[3].z = f64::NAN;
    assert_eq!(register_to_prior(&nan, &c, &RegistrationParams::default()), Err(FitError::NonFiniteInput { index: 3 }));
    assert!(register_to_prior(&c, &nan, &RegistrationParams::default()).is_err());
    // Far away observation: nothing within the gate, prior kept, no NaN.
    let far: Vec<_> = c.iter().map(|p| p + Vector3::new(1.0, 0.0, 0.0)).collect();
    let r = register_to_prior(&far, &c, &RegistrationParams::default()).unwrap();
    assert_eq!(r.visible_count(), 0);
    assert!(r.fused.iter().all(|p| p.coords.iter().all(|v| v.is_finite())));
}

#[test]
fn fps_spreads_the_samples() {
    let c = cable();
    let idx = shapeservo_shape::farthest_point_sampling(&c, 8).unwrap();
    assert_eq!(idx[0], 0);
    assert!(idx.contains(&63), "the far end is picked early: {idx:?}");
    // Minimum pairwise distance of FPS beats taking the first 8 points.
    let min_dist = |ids: &[usize]| {
        let mut m = f64::INFINITY;
        for a in 0..ids.len() {
            for b in 0..a {
                m = m.min((c[ids[a]] - c[ids[b]]).norm());
            }
        }
        m
    };
    assert!(min_dist(&idx) > 5.0 * min_dist(&(0..8).collect::<Vec<_>>()));
}
