//! Which driver the node runs: the kinematic dry run, the sim world or a UR arm over RTDE.

use std::path::{Path, PathBuf};

use shapeservo_protocol as protocol;
use shapeservo_sim::{ObjectKind, Scenario, StepReport, World};

use crate::clock::{Clock, MonotonicClock};
use crate::config::DriverConfig;
use crate::driver::{KinematicDriver, RobotDriver};
use crate::error::RobotError;
use crate::rtde::UrRtdeDriver;
use crate::sim::SimDriver;


/// A driver the node can run: a [`RobotDriver`] that can move to the
/// blocking pool, and optionally expose a simulated world to publish.
pub trait EdgeDriver: RobotDriver + Send + 'static {
    /// The simulated world and the report of its last step, for drivers
    /// that host one.
    fn sim_world(&self) -> Option<(&World, Option<&StepReport>)> {
        None
    }

    /// Places the sim world's occluder (`None`: back to the scenario's schedule).
    /// Returns false for drivers without a sim world, which ignore it.
    fn set_sim_occluder(&mut self, _occluder: Option<&protocol::OccluderRect>) -> bool {
        false
    }
}

impl EdgeDriver for KinematicDriver {}

impl EdgeDriver for SimDriver {
    fn sim_world(&self) -> Option<(&World, Option<&StepReport>)> {
        Some((self.world(), self.last_report()))
    }

    fn set_sim_occluder(&mut self, occluder: Option<&protocol::OccluderRect>) -> bool {
        self.set_occluder(occluder);
        true
    }
}

impl<C: Clock + 'static> EdgeDriver for UrRtdeDriver<C> {}

/// The driver chosen by a [`DriverConfig`].
#[derive(Debug)]
pub enum NodeDriver {
    /// Ideal integrator.
    Kinematic(KinematicDriver),
    /// Simulated world.
    Sim(Box<SimDriver>),
    /// Universal Robots arm over RTDE.
    UrRtde(Box<UrRtdeDriver<MonotonicClock>>),
}

impl NodeDriver {
    /// Builds the driver of `config`. For the sim driver, `scenario_override`
    /// (the `--scenario` flag) wins over the file's `scenario_file`, which
    /// wins over `object`. Connecting to a UR blocks for the handshake.
    pub fn build(config: &DriverConfig, scenario_override: Option<&Path>) -> Result<Self, RobotError> {
        match config {
            DriverConfig::Kinematic { initial_position_m } => Ok(NodeDriver::Kinematic(
                KinematicDriver::new(nalgebra::Vector3::from(*initial_position_m))?,
            )),
            DriverConfig::UrRtde(rtde) => Ok(NodeDriver::UrRtde(Box::new(UrRtdeDriver::connect(
                rtde.clone(),
                MonotonicClock::new(),
            )?))),
            DriverConfig::Sim { scenario_file, object } => {
                let scenario = sim_scenario(scenario_override, scenario_file.as_deref(), *object)?;
                Ok(NodeDriver::Sim(Box::new(SimDriver::from_scenario(&scenario)?)))
            }
        }
    }
}

pub(super) fn sim_scenario(
    cli: Option<&Path>,
    file: Option<&Path>,
    object: Option<ObjectKind>,
) -> Result<Scenario, RobotError> {
    if let Some(path) = cli.or(file) {
        let text = std::fs::read_to_string(path)
            .map_err(|source| RobotError::ReadFile { path: PathBuf::from(path), source })?;
        return Ok(Scenario::from_json_str(&text)?);
    }
    match object {
        Some(kind) => Ok(Scenario::default_for(kind)),
        None => Err(RobotError::InvalidConfig(
            "the sim driver needs a scenario: --scenario FILE, driver.scenario_file or driver.object"
                .into(),
        )),
    }
}

impl RobotDriver for NodeDriver {
    fn read_position(&mut self) -> Result<nalgebra::Vector3<f64>, RobotError> {
        match self {
            NodeDriver::Kinematic(d) => d.read_position(),
            NodeDriver::Sim(d) => d.read_position(),
            NodeDriver::UrRtde(d) => d.read_position(),
        }
    }

    fn apply_velocity(&mut self, u_mps: &nalgebra::Vector3<f64>, dt_s: f64) -> Result<(), RobotError> {
        match self {
            NodeDriver::Kinematic(d) => d.apply_velocity(u_mps, dt_s),
            NodeDriver::Sim(d) => d.apply_velocity(u_mps, dt_s),
            NodeDriver::UrRtde(d) => d.apply_velocity(u_mps, dt_s),
        }
    }

    fn stop(&mut self) -> Result<(), RobotError> {
        match self {
            NodeDriver::Kinematic(d) => d.stop(),
            NodeDriver::Sim(d) => d.stop(),
            NodeDriver::UrRtde(d) => d.stop(),
        }
    }
}

impl EdgeDriver for NodeDriver {
    fn sim_world(&self) -> Option<(&World, Option<&StepReport>)> {
        match self {
            NodeDriver::Sim(d) => d.sim_world(),
            NodeDriver::Kinematic(_) | NodeDriver::UrRtde(_) => None,
        }
    }

    fn set_sim_occluder(&mut self, occluder: Option<&protocol::OccluderRect>) -> bool {
        match self {
            NodeDriver::Sim(d) => d.set_sim_occluder(occluder),
            NodeDriver::Kinematic(_) | NodeDriver::UrRtde(_) => false,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sim_scenario_needs_a_source() {
        assert!(matches!(sim_scenario(None, None, None), Err(RobotError::InvalidConfig(_))));
        let s = sim_scenario(None, None, Some(ObjectKind::Plate)).unwrap();
        assert_eq!(s.kind(), ObjectKind::Plate);
        let missing = Path::new("/nonexistent/scenario.json");
        assert!(matches!(sim_scenario(Some(missing), None, Some(ObjectKind::Plate)), Err(RobotError::ReadFile { .. })));
    }
}
