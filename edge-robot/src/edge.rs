//! The node core: one tick = take the latest command, govern it, drive.

use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

use crate::config::SafetyConfig;
use crate::driver::RobotDriver;
use crate::error::RobotError;
use crate::governor::{
    PayloadFault, Rejection, SafetyCounters, SafetyEvent, SafetyGovernor, VelocityCommand,
};

/// What the node publishes after each tick.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RobotStatus {
    /// Tick counter of this node, starting at 0.
    pub seq: u64,
    /// Edge time of the tick (s).
    pub time_s: f64,
    /// Measured TCP position at the start of the tick; `None` when the
    /// driver could not read it.
    pub position_m: Option<Vector3<f64>>,
    /// Velocity sent to the driver for this tick (zero on any stop) (m/s).
    pub velocity_mps: Vector3<f64>,
    /// Sequence number of the command that shaped the velocity, if any.
    pub applied_command_seq: Option<u64>,
    /// Whether the emergency stop is latched.
    pub estop_engaged: bool,
    /// The driver's error in this tick, if any, as text.
    pub driver_fault: Option<String>,
    /// Totals since start.
    pub counters: SafetyCounters,
    /// Events since the previous tick.
    pub events: Vec<SafetyEvent>,
}

/// Generic robot edge node over any [`RobotDriver`].
#[derive(Debug)]
pub struct RobotEdge<D: RobotDriver> {
    driver: D,
    governor: SafetyGovernor,
    seq: u64,
    pending_events: Vec<SafetyEvent>,
}

impl<D: RobotDriver> RobotEdge<D> {
    /// A node driving `driver` under `safety` limits.
    pub fn new(driver: D, safety: SafetyConfig) -> Result<Self, RobotError> {
        Ok(Self { driver, governor: SafetyGovernor::new(safety)?, seq: 0, pending_events: Vec::new() })
    }

    /// Runs one tick at edge time `now_s`. `command` is the latest command
    /// received since the previous tick, if any; it goes through the
    /// governor's checks before anything else happens. Never fails: driver
    /// errors are reported in the status, after a stop has been attempted.
    pub fn tick(&mut self, now_s: f64, command: Option<&VelocityCommand>) -> RobotStatus {
        if let Some(cmd) = command
            && let Err(why) = self.governor.offer(now_s, cmd)
        {
            tracing::debug!(seq = cmd.seq, sender = %cmd.sender, %why, "command not accepted");
        }

        let (position, velocity, applied_seq, fault) = match self.driver.read_position() {
            Ok(r) => {
                let out = self.governor.step(now_s, &r);
                self.pending_events.extend(out.events);
                let dt = self.governor.config().tick_period_s;
                let result = if out.hard_stop {
                    self.driver.stop()
                } else {
                    self.driver.apply_velocity(&out.velocity_mps, dt)
                };
                match result {
                    Ok(()) => (Some(r), out.velocity_mps, out.applied_seq, None),
                    Err(e) => (Some(r), Vector3::zeros(), None, Some(self.fail(e))),
                }
            }
            Err(e) => (None, Vector3::zeros(), None, Some(self.fail(e))),
        };

        let late_events = self.governor.take_events();
        self.pending_events.extend(late_events);
        let status = RobotStatus {
            seq: self.seq,
            time_s: now_s,
            position_m: position,
            velocity_mps: velocity,
            applied_command_seq: applied_seq,
            estop_engaged: self.governor.estop_engaged(),
            driver_fault: fault,
            counters: self.governor.counters().clone(),
            events: std::mem::take(&mut self.pending_events),
        };
        self.seq += 1;
        status
    }

    fn fail(&mut self, error: RobotError) -> String {
        tracing::warn!(%error, "robot driver fault; stopping");
        if let Err(stop_error) = self.driver.stop() {
            tracing::warn!(%stop_error, "stop after driver fault also failed");
        }
        self.governor.notify_motion_interrupted();
        error.to_string()
    }

    /// Offers a command to the governor outside a tick, at edge time
    /// `now_s` (its receipt time). Several commands may be offered between
    /// ticks; the last accepted one is in force at the next tick.
    pub fn offer(&mut self, now_s: f64, command: &VelocityCommand) -> Result<(), Rejection> {
        self.governor.offer(now_s, command)
    }

    /// Counts a command payload refused before it became a command.
    pub fn record_payload_fault(&mut self, fault: PayloadFault) {
        self.governor.record_payload_fault(fault);
    }

    /// Counts a command refused on receipt for its sender.
    pub fn record_unauthorised(&mut self) {
        self.governor.record_unauthorised();
    }

    /// Latches the emergency stop and stops the driver at once, without
    /// waiting for the next tick.
    pub fn engage_estop(&mut self) -> Result<(), RobotError> {
        self.governor.engage_estop();
        self.driver.stop()
    }

    /// Releases the emergency stop; motion needs a fresh command.
    pub fn reset_estop(&mut self) {
        self.governor.reset_estop();
    }

    /// The governor, for its counters and limits.
    pub fn governor(&self) -> &SafetyGovernor {
        &self.governor
    }

    /// The driver.
    pub fn driver(&self) -> &D {
        &self.driver
    }

    /// Gives the driver back.
    pub fn into_driver(self) -> D {
        self.driver
    }

    /// The driver, mutably (for driver-specific operations such as a link
    /// reset).
    pub fn driver_mut(&mut self) -> &mut D {
        &mut self.driver
    }
}
