//! Where the occluder goes: a square between the camera and the object that sweeps back
//! and forth along the object during a window of servo ticks. A fixed occluder is a sweep
//! whose two ends are the same.

use nalgebra::Point3;
use serde::{Deserialize, Serialize};
use shapeservo_sim::{Camera, OccluderState, World};

/// A square occluder between the camera and the object that moves along it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct OccluderSchedule {
    /// First servo tick it covers (servo ticks count from the end of the exploration).
    pub start_tick: u64,
    /// First servo tick it no longer covers.
    pub end_tick: u64,
    /// Side of the square, m.
    pub size_m: f64,
    /// Where along the object (0 = first point, 1 = last) its centre sweeps between.
    pub sweep: [f64; 2],
    /// Ticks of one sweep back and forth.
    pub period_ticks: f64,
    /// Fraction of the way from the object towards the camera it sits at.
    pub towards_camera: f64,
}

impl Default for OccluderSchedule {
    fn default() -> Self {
        Self { start_tick: 5, end_tick: 60, size_m: 0.07, sweep: [0.35, 0.75], period_ticks: 40.0, towards_camera: 0.4 }
    }
}

impl OccluderSchedule {
    /// A square of side `size_m` that stays over the point `at` of the way along the
    /// object (it follows the object as it moves), for servo ticks `ticks`.
    pub fn fixed(ticks: std::ops::Range<u64>, at: f64, size_m: f64, towards_camera: f64) -> Self {
        Self { start_tick: ticks.start, end_tick: ticks.end, size_m, sweep: [at, at], period_ticks: 40.0, towards_camera }
    }

    /// Checks every field.
    pub fn validate(&self) -> anyhow::Result<()> {
        anyhow::ensure!(self.start_tick < self.end_tick, "occluder: start_tick must be below end_tick");
        anyhow::ensure!(self.size_m.is_finite() && self.size_m > 0.0 && self.size_m < 1.0, "occluder: size_m must be in (0, 1) m");
        anyhow::ensure!(self.sweep.iter().all(|f| (0.0..=1.0).contains(f)), "occluder: sweep positions must be in [0, 1]");
        anyhow::ensure!(self.period_ticks.is_finite() && self.period_ticks >= 2.0, "occluder: period_ticks must be ≥ 2");
        anyhow::ensure!(
            self.towards_camera.is_finite() && self.towards_camera > 0.0 && self.towards_camera < 1.0,
            "occluder: towards_camera must be in (0, 1)"
        );
        Ok(())
    }

    /// Whether servo tick `tick` lies in the schedule's window.
    pub fn covers(&self, tick: u64) -> bool {
        (self.start_tick..self.end_tick).contains(&tick)
    }

    /// The occluder at servo tick `tick` over `world` seen by `camera`, absent outside the
    /// window. `phase` (radians) shifts where in its sweep it starts.
    pub fn at(&self, tick: u64, phase: f64, world: &World, camera: &Camera) -> anyhow::Result<OccluderState> {
        Ok(match self.center_at(tick, phase, world, camera)? {
            Some(center) => world.occluder_facing_camera(center, self.size_m, self.size_m),
            None => OccluderState::absent(),
        })
    }

    /// Where the occluder's centre is at servo tick `tick` (world frame, m), none outside
    /// the window: the point of the object it covers, moved `towards_camera` of the way to
    /// the camera's optical centre.
    pub fn center_at(&self, tick: u64, phase: f64, world: &World, camera: &Camera) -> anyhow::Result<Option<Point3<f64>>> {
        if !self.covers(tick) {
            return Ok(None);
        }
        let points = world.object_points(64)?;
        let t = (tick - self.start_tick) as f64;
        let [a, b] = self.sweep;
        let along = a + (b - a) * 0.5 * (1.0 - (2.0 * std::f64::consts::PI * t / self.period_ticks + phase).cos());
        let at = points[((points.len() - 1) as f64 * along).round() as usize];
        let eye = camera.extrinsics().optical_center_world();
        let center = at + (eye - at) * self.towards_camera;
        Ok(Some(Point3::from(center.coords)))
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use shapeservo_sim::{ObjectKind, Scenario};

    #[test]
    fn a_fixed_occluder_hides_part_of_the_cable_only_inside_its_window() {
        let scenario = Scenario::default_for(ObjectKind::Cable);
        let world = World::new(&scenario).unwrap();
        let camera = Camera::new(&scenario).unwrap();
        let schedule = OccluderSchedule::fixed(10..25, 0.55, 0.075, 0.4);
        schedule.validate().unwrap();
        assert!(!schedule.at(9, 0.0, &world, &camera).unwrap().present);
        assert!(!schedule.at(25, 0.0, &world, &camera).unwrap().present);
        let state = schedule.at(10, 0.0, &world, &camera).unwrap();
        assert!(state.present);
        let points = world.object_points(64).unwrap();
        let mut covered = world.clone();
        covered.set_occluder_override(Some(state));
        let hidden = covered.occluded(&points).iter().filter(|h| **h).count() as f64 / 64.0;
        assert!(hidden > 0.15 && hidden < 0.6, "hidden fraction {hidden}");
    }

    #[test]
    fn bad_schedules_are_refused() {
        let bad = [
            OccluderSchedule { start_tick: 5, end_tick: 5, ..OccluderSchedule::default() },
            OccluderSchedule { size_m: 0.0, ..OccluderSchedule::default() },
            OccluderSchedule { sweep: [0.2, 1.2], ..OccluderSchedule::default() },
            OccluderSchedule { period_ticks: 1.0, ..OccluderSchedule::default() },
            OccluderSchedule { towards_camera: 1.0, ..OccluderSchedule::default() },
        ];
        for s in bad {
            assert!(s.validate().is_err(), "{s:?} passed");
        }
    }
}
