//! Motor babbling: small random motions inside the workspace, recorded as the
//! SPN's training data (§VII-C: (c_k, r_k, u_k, c_{k+1}) with occlusion masks).

use nalgebra::{Point3, Vector3};
use serde::{Deserialize, Serialize};

use crate::error::SimError;
use crate::rng::SplitMix;
use crate::scenario::Scenario;
use crate::world::World;

/// The babbling walk (§VII-C's small random motions): each axis's velocity an AR(1)
/// process, `persistence · u + √(1 − persistence²) · speed · ξ` with ξ uniform in [−1, 1],
/// clamped to ±speed and turned back before it would leave `[lo, hi]` in one step. Used
/// by [`babble`] in the sim and by `shapeservo babble` on an arm.
#[derive(Debug, Clone)]
pub struct BabbleWalk {
    rng: SplitMix,
    speed_mps: f64,
    persistence: f64,
    velocity: Vector3<f64>,
}

impl BabbleWalk {
    pub fn new(speed_mps: f64, persistence: f64, seed: u64) -> Self {
        Self { rng: SplitMix::new(seed), speed_mps, persistence, velocity: Vector3::zeros() }
    }

    /// The velocity for the next `period_s` from `position`, kept within `[lo, hi]`.
    pub fn next(&mut self, position: &Vector3<f64>, lo: &Vector3<f64>, hi: &Vector3<f64>, period_s: f64) -> Vector3<f64> {
        let innovation = (1.0 - self.persistence * self.persistence).sqrt();
        for axis in 0..3 {
            let v = self.persistence * self.velocity[axis] + innovation * self.speed_mps * self.rng.symmetric();
            let mut v = v.clamp(-self.speed_mps, self.speed_mps);
            let next = position[axis] + v * period_s;
            // Turn back before the bound, so babbling never hits the wall.
            if next < lo[axis] {
                v = v.abs();
            } else if next > hi[axis] {
                v = -v.abs();
            }
            self.velocity[axis] = v;
        }
        self.velocity
    }
}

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
    let mut walk = BabbleWalk::new(p.speed_limit_mps, p.velocity_persistence, seed);
    let lo = Vector3::from(g.workspace_min_m).add_scalar(p.margin_m);
    let hi = Vector3::from(g.workspace_max_m).add_scalar(-p.margin_m);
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
        let u = walk.next(&r.coords, &lo, &hi, p.period_s);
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
