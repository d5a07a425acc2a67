//! The interface every robot backend implements, and an ideal kinematic
//! backend.

use nalgebra::Vector3;

use crate::error::RobotError;

/// A robot that can report its tool centre point (TCP) and follow a linear
/// velocity. Implementations do no safety checks of their own beyond refusing
/// non-finite input: the [`SafetyGovernor`](crate::SafetyGovernor) in front
/// of them is where the limits live.
pub trait RobotDriver {
    /// Latest measured TCP position r in the robot base frame (m).
    fn read_position(&mut self) -> Result<Vector3<f64>, RobotError>;

    /// Moves the TCP with linear velocity `u_mps` for one tick of `dt_s`
    /// seconds (Δr = u·Δt). A driver that streams to a controller sends the
    /// velocity once; it never repeats it on its own after an error.
    fn apply_velocity(&mut self, u_mps: &Vector3<f64>, dt_s: f64) -> Result<(), RobotError>;

    /// Stops motion now, with the controller's own deceleration.
    fn stop(&mut self) -> Result<(), RobotError>;
}

impl<D: RobotDriver + ?Sized> RobotDriver for Box<D> {
    fn read_position(&mut self) -> Result<Vector3<f64>, RobotError> {
        (**self).read_position()
    }
    fn apply_velocity(&mut self, u_mps: &Vector3<f64>, dt_s: f64) -> Result<(), RobotError> {
        (**self).apply_velocity(u_mps, dt_s)
    }
    fn stop(&mut self) -> Result<(), RobotError> {
        (**self).stop()
    }
}

/// An ideal point end effector: r ← r + u·Δt exactly. Used for dry runs and
/// as the ground truth in the governor's property tests.
#[derive(Debug, Clone)]
pub struct KinematicDriver {
    position_m: Vector3<f64>,
    velocity_mps: Vector3<f64>,
    stops: u64,
}

impl KinematicDriver {
    /// An end effector at rest at `initial_position_m`.
    pub fn new(initial_position_m: Vector3<f64>) -> Result<Self, RobotError> {
        if !initial_position_m.iter().all(|v| v.is_finite()) {
            return Err(RobotError::NonFinite("initial position"));
        }
        Ok(Self { position_m: initial_position_m, velocity_mps: Vector3::zeros(), stops: 0 })
    }

    /// Current position, without the trait's `&mut`.
    pub fn position_m(&self) -> Vector3<f64> {
        self.position_m
    }

    /// Velocity applied at the last tick.
    pub fn velocity_mps(&self) -> Vector3<f64> {
        self.velocity_mps
    }

    /// How many times `stop` was called.
    pub fn stop_count(&self) -> u64 {
        self.stops
    }
}

impl RobotDriver for KinematicDriver {
    fn read_position(&mut self) -> Result<Vector3<f64>, RobotError> {
        Ok(self.position_m)
    }

    fn apply_velocity(&mut self, u_mps: &Vector3<f64>, dt_s: f64) -> Result<(), RobotError> {
        if !u_mps.iter().all(|v| v.is_finite()) {
            return Err(RobotError::NonFinite("velocity"));
        }
        if !dt_s.is_finite() || dt_s < 0.0 {
            return Err(RobotError::NonFinite("time step"));
        }
        self.position_m += u_mps * dt_s;
        self.velocity_mps = *u_mps;
        Ok(())
    }

    fn stop(&mut self) -> Result<(), RobotError> {
        self.velocity_mps = Vector3::zeros();
        self.stops += 1;
        Ok(())
    }
}
