//! [`RobotDriver`] over the simulated world of `shapeservo-sim`.

use nalgebra::Vector3;
use shapeservo_sim::{Scenario, StepReport, World};

use crate::driver::RobotDriver;
use crate::error::RobotError;

/// Drives the gripper of a [`World`]. The world is quasi-static: it changes
/// only when stepped, so `stop` has nothing to halt, and world time advances
/// only on ticks that apply a velocity (zero included).
#[derive(Debug)]
pub struct SimDriver {
    world: World,
    last_report: Option<StepReport>,
}

impl SimDriver {
    /// Wraps an existing world.
    pub fn new(world: World) -> Self {
        Self { world, last_report: None }
    }

    /// Builds the world of `scenario`.
    pub fn from_scenario(scenario: &Scenario) -> Result<Self, RobotError> {
        Ok(Self::new(World::new(scenario)?))
    }

    /// The world, for snapshots and rendering.
    pub fn world(&self) -> &World {
        &self.world
    }

    /// Gives the world back.
    pub fn into_world(self) -> World {
        self.world
    }

    /// Holds the world's occluder at `occluder`, facing the camera, from now on;
    /// `None` gives it back to the scenario's schedule.
    pub fn set_occluder(&mut self, occluder: Option<&shapeservo_protocol::OccluderRect>) {
        let state = occluder.map(|o| {
            let [x, y, z] = o.center_m;
            self.world.occluder_facing_camera(nalgebra::Point3::new(x, y, z), o.width_m, o.height_m)
        });
        self.world.set_occluder_override(state);
    }

    /// What the last step did (solver statistics, workspace wall contact).
    pub fn last_report(&self) -> Option<&StepReport> {
        self.last_report.as_ref()
    }
}

impl RobotDriver for SimDriver {
    fn read_position(&mut self) -> Result<Vector3<f64>, RobotError> {
        Ok(self.world.gripper_position().coords)
    }

    fn apply_velocity(&mut self, u_mps: &Vector3<f64>, dt_s: f64) -> Result<(), RobotError> {
        let report = self.world.step(*u_mps, dt_s)?;
        if let Some(v) = &report.workspace_violation {
            // The governor's box should lie inside the world's; contact with
            // the world's wall means the two configs disagree.
            tracing::warn!(axes = ?v.axes, "simulated gripper hit the world's workspace wall");
        }
        self.last_report = Some(report);
        Ok(())
    }

    fn stop(&mut self) -> Result<(), RobotError> {
        Ok(())
    }
}
