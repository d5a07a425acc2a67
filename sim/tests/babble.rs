//! Motor babbling data (§VII-C).

#![allow(clippy::unwrap_used, clippy::expect_used, clippy::panic)]

use shapeservo_sim::{BabbleSample, ObjectKind, OccluderState, Scenario, World, babble};

#[test]
fn babbling_records_consistent_transitions_inside_the_workspace() {
    let mut s = Scenario::default_for(ObjectKind::Cable);
    s.sample_points = 32;
    let samples = babble(&s, 60, 3).unwrap();
    assert_eq!(samples.len(), 60);
    let g = &s.gripper;
    let limit = s.babble.speed_limit_mps;
    let dt = s.babble.period_s;
    for (k, x) in samples.iter().enumerate() {
        assert_eq!(x.c_k.len(), 32);
        assert_eq!(x.c_next.len(), 32);
        assert_eq!(x.visible_k.len(), 32);
        assert_eq!(x.tick, k as u64);
        assert!(x.u_k.iter().all(|u| u.abs() <= limit + 1e-15));
        for axis in 0..3 {
            assert!(x.r_k[axis] >= g.workspace_min_m[axis] && x.r_k[axis] <= g.workspace_max_m[axis]);
        }
        if let Some(next) = samples.get(k + 1) {
            assert_eq!(x.c_next, next.c_k);
            assert_eq!(x.visible_next, next.visible_k);
            assert!(((next.r_k - x.r_k) - x.u_k * dt).norm() < 1e-12);
        }
    }
    // The motion is not trivial: the gripper wanders.
    let travel: f64 = samples.windows(2).map(|w| (w[1].r_k - w[0].r_k).norm()).sum();
    assert!(travel > 0.03, "travel {travel}");
    // The default occluder sweeps across the view during the run's 6 s? It
    // starts outside, so the first samples are fully visible.
    assert!(samples[0].visible_k.iter().all(|v| *v));
}

#[test]
fn babbling_is_deterministic_and_serialisable() {
    let s = Scenario::default_for(ObjectKind::Loop);
    let a = babble(&s, 10, 11).unwrap();
    let b = babble(&s, 10, 11).unwrap();
    let c = babble(&s, 10, 12).unwrap();
    assert_eq!(a, b);
    assert_ne!(a, c);
    let json = serde_json::to_string(&a).unwrap();
    let back: Vec<BabbleSample> = serde_json::from_str(&json).unwrap();
    assert_eq!(back, a);
}

#[test]
fn masks_follow_the_occluder() {
    let s = Scenario::default_for(ObjectKind::Cable);
    let mut w = World::new(&s).unwrap();
    // Mid-sweep the cardboard covers part of the cable.
    w.set_time(10.0).unwrap();
    let occ = w.occluder_state().clone();
    assert!(occ.present);
    let pts = w.object_points(64).unwrap();
    let hidden = w.occluded(&pts);
    assert!(hidden.iter().any(|h| *h), "the default sweep should cover the cable at t = 10 s");
    w.set_occluder_state(OccluderState::absent());
    assert!(w.occluded(&pts).iter().all(|h| !h));
}
