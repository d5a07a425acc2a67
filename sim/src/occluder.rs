//! The occluder: a flat cardboard rectangle between the camera and the object,
//! moved by the scenario's schedule. It always faces the camera, its width
//! horizontal.

use nalgebra::{Matrix3, Point3, Rotation3, Vector3};
use serde::{Deserialize, Serialize};

use crate::rng::SplitMix;
use crate::scenario::{OccluderParams, OccluderSchedule, Waypoint};

/// Where the occluder is at one instant. Serde, so it travels in a `WorldSnapshot`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct OccluderState {
    /// False when the schedule is `off`: nothing is drawn and nothing is hidden.
    pub present: bool,
    /// Centre of the rectangle, world frame, m.
    pub center_m: Point3<f64>,
    /// World-from-occluder rotation: local x is the width, local y the height,
    /// local z the normal (towards the camera).
    pub rotation: Rotation3<f64>,
    /// Half width, m.
    pub half_width_m: f64,
    /// Half height, m.
    pub half_height_m: f64,
}

impl OccluderState {
    /// An absent occluder.
    pub fn absent() -> Self {
        OccluderState {
            present: false,
            center_m: Point3::origin(),
            rotation: Rotation3::identity(),
            half_width_m: 0.0,
            half_height_m: 0.0,
        }
    }

    /// A present occluder at `center_m`, facing the point `eye_m`.
    pub fn facing(center_m: Point3<f64>, eye_m: &Point3<f64>, width_m: f64, height_m: f64) -> Self {
        let normal = (eye_m - center_m).try_normalize(1e-12).unwrap_or_else(Vector3::z);
        let across = Vector3::z()
            .cross(&normal)
            .try_normalize(1e-9)
            .unwrap_or_else(Vector3::x);
        let up = normal.cross(&across);
        let rotation = Rotation3::from_matrix_unchecked(Matrix3::from_columns(&[across, up, normal]));
        OccluderState {
            present: true,
            center_m,
            rotation,
            half_width_m: 0.5 * width_m,
            half_height_m: 0.5 * height_m,
        }
    }

    /// The four corners, counter-clockwise in the occluder plane.
    pub fn corners(&self) -> [Point3<f64>; 4] {
        let across = self.rotation * Vector3::x() * self.half_width_m;
        let up = self.rotation * Vector3::y() * self.half_height_m;
        [
            self.center_m - across - up,
            self.center_m + across - up,
            self.center_m + across + up,
            self.center_m - across + up,
        ]
    }

    /// Whether the segment from the optical centre `eye_m` to `point_m` passes
    /// through the rectangle, i.e. the occluder hides the point (world frame).
    pub fn hides(&self, eye_m: &Point3<f64>, point_m: &Point3<f64>) -> bool {
        if !self.present {
            return false;
        }
        let normal = self.rotation * Vector3::z();
        let ray = point_m - eye_m;
        let denom = normal.dot(&ray);
        if denom.abs() < 1e-15 {
            return false;
        }
        let t = normal.dot(&(self.center_m - eye_m)) / denom;
        if !(t > 0.0 && t < 1.0) {
            return false;
        }
        let hit = eye_m + ray * t - self.center_m;
        let local = self.rotation.inverse() * hit;
        local.x.abs() <= self.half_width_m && local.y.abs() <= self.half_height_m
    }
}

/// Evaluates the schedule of one scenario over time.
#[derive(Clone, Debug)]
pub struct Occluder {
    params: OccluderParams,
    eye_m: Point3<f64>,
    /// Random-walk knots generated so far (knot k at time k·interval).
    knots: Vec<Point3<f64>>,
    walk_rng: Option<SplitMix>,
}

impl Occluder {
    /// `eye_m`: the camera's optical centre, which the rectangle faces.
    pub fn new(params: &OccluderParams, eye_m: Point3<f64>) -> Self {
        let (knots, walk_rng) = match &params.schedule {
            OccluderSchedule::RandomWalk { seed, start_m, .. } => {
                (vec![Point3::from(*start_m)], Some(SplitMix::new(*seed)))
            }
            _ => (Vec::new(), None),
        };
        Occluder { params: params.clone(), eye_m, knots, walk_rng }
    }

    /// The occluder at time `time_s` (deterministic; the random walk depends only
    /// on its seed and the time).
    pub fn state_at(&mut self, time_s: f64) -> OccluderState {
        let center = match &self.params.schedule {
            OccluderSchedule::Off => return OccluderState::absent(),
            OccluderSchedule::Waypoints { points, repeat } => waypoint_center(points, *repeat, time_s),
            OccluderSchedule::RandomWalk { step_std_m, interval_s, min_m, max_m, .. } => {
                let (step, interval, lo, hi) = (*step_std_m, *interval_s, *min_m, *max_m);
                let t = time_s.max(0.0) / interval;
                let k = t.floor();
                let frac = t - k;
                let k = if k.is_finite() { k as usize } else { 0 };
                self.extend_walk(k + 1, step, lo, hi);
                let a = self.knots[k.min(self.knots.len() - 1)];
                let b = self.knots[(k + 1).min(self.knots.len() - 1)];
                a + (b - a) * frac
            }
        };
        OccluderState::facing(center, &self.eye_m, self.params.width_m, self.params.height_m)
    }

    fn extend_walk(&mut self, last: usize, step_std_m: f64, lo: [f64; 3], hi: [f64; 3]) {
        // Bound the history kept for absurd times; 10⁷ knots is days of walk.
        let last = last.min(10_000_000);
        let Some(rng) = self.walk_rng.as_mut() else { return };
        while self.knots.len() <= last {
            let prev = self.knots[self.knots.len() - 1];
            let mut next = prev;
            for axis in 0..3 {
                let mut v = prev[axis] + step_std_m * rng.normal();
                // Reflect at the walls of the box (twice covers any step ≤ box size).
                for _ in 0..2 {
                    if v < lo[axis] {
                        v = 2.0 * lo[axis] - v;
                    }
                    if v > hi[axis] {
                        v = 2.0 * hi[axis] - v;
                    }
                }
                next[axis] = v.clamp(lo[axis], hi[axis]);
            }
            self.knots.push(next);
        }
    }
}

fn waypoint_center(points: &[Waypoint], repeat: bool, time_s: f64) -> Point3<f64> {
    let first = &points[0];
    let last = &points[points.len() - 1];
    let mut t = time_s;
    let span = last.time_s - first.time_s;
    if repeat && span > 0.0 && t > last.time_s {
        t = first.time_s + (t - first.time_s).rem_euclid(span);
    }
    if t <= first.time_s || points.len() == 1 {
        return Point3::from(first.center_m);
    }
    if t >= last.time_s {
        return Point3::from(last.center_m);
    }
    for w in points.windows(2) {
        if t <= w[1].time_s {
            let s = (t - w[0].time_s) / (w[1].time_s - w[0].time_s);
            let a = Point3::from(w[0].center_m);
            let b = Point3::from(w[1].center_m);
            return a + (b - a) * s;
        }
    }
    Point3::from(last.center_m)
}
