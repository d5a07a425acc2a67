//! Motor babbling: small random motions inside the workspace, recorded as the
//! SPN's training data (§VII-C: (c_k, r_k, u_k, c_{k+1}) with occlusion masks).

use nalgebra::{Point3, Vector3};
use serde::{Deserialize, Serialize};

use crate::error::SimError;
use crate::rng::SplitMix;
use crate::scenario::Scenario;
use crate::world::World;

/// One transition of the babbling run.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct BabbleSample {
    /// World tick at which `c_k` was observed.
    pub tick: u64,
    /// c_k: N ordered equidistant object points, camera frame, m (eq. (1)).
    pub c_k: Vec<Point3<f64>>,
    /// r_k: gripper position, world (robot base) frame, m.
    pub r_k: Point3<f64>,
    /// u_k: commanded velocity, m/s; the gripper moved by u_k·Δt.
    pub u_k: Vector3<f64>,
    /// c_{k+1}, camera frame, m.
    pub c_next: Vec<Point3<f64>>,
    /// Whether each point of c_k is seen: inside the image and not behind the occluder.
    pub visible_k: Vec<bool>,
    /// The same for c_{k+1}.
    pub visible_next: Vec<bool>,
}

/// Drives a fresh world of `scenario` for `samples` control periods with a
/// smoothly varying random velocity (per axis within the speed limit, kept
/// `margin_m` inside the workspace) and records every transition. The occluder
/// follows the scenario's schedule. Same scenario and seed, same samples.
pub fn babble(scenario: &Scenario, samples: usize, seed: u64) -> Result<Vec<BabbleSample>, SimError> {
    let mut world = World::new(scenario)?;
    let p = &scenario.babble;
    let g = &scenario.gripper;
    let n = scenario.sample_points;
    let k = scenario.camera.intrinsics;
    let mut rng = SplitMix::new(seed);
    let innovation = (1.0 - p.velocity_persistence * p.velocity_persistence).sqrt();
    let mut u: Vector3<f64> = Vector3::zeros();
    let observe = |world: &World| -> Result<(Vec<Point3<f64>>, Vec<bool>), SimError> {
        let points_world = world.object_points(n)?;
        let hidden = world.occluded(&points_world);
        let iso = world.camera_from_world();
        let points: Vec<Point3<f64>> = points_world.iter().map(|p| iso * p).collect();
        let visible = points
            .iter()
            .zip(&hidden)
            .map(|(pc, h)| !h && k.project(pc).and_then(|px| k.pixel_index(&px)).is_some())
            .collect();
        Ok((points, visible))
    };
    let (mut c, mut visible) = observe(&world)?;
    let mut out = Vec::with_capacity(samples);
    for _ in 0..samples {
        let r = world.gripper_position();
        for axis in 0..3 {
            let v = p.velocity_persistence * u[axis] + innovation * p.speed_limit_mps * rng.symmetric();
            u[axis] = v.clamp(-p.speed_limit_mps, p.speed_limit_mps);
            let next = r[axis] + u[axis] * p.period_s;
            let lo = g.workspace_min_m[axis] + p.margin_m;
            let hi = g.workspace_max_m[axis] - p.margin_m;
            // Turn back before the margin, so babbling never hits the wall.
            if next < lo {
                u[axis] = u[axis].abs();
            } else if next > hi {
                u[axis] = -u[axis].abs();
            }
        }
        let tick = world.tick();
        let report = world.step(u, p.period_s)?;
        if report.workspace_violation.is_some() {
            return Err(SimError::InvalidInput(
                "babbling left the workspace: the margin is smaller than one control step".into(),
            ));
        }
        let (c_next, visible_next) = observe(&world)?;
        out.push(BabbleSample {
            tick,
            c_k: std::mem::replace(&mut c, c_next.clone()),
            r_k: r,
            u_k: u,
            c_next,
            visible_k: std::mem::replace(&mut visible, visible_next.clone()),
            visible_next,
        });
    }
    Ok(out)
}
