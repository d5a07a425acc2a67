//! Configuration of the safety limits and of the drivers, read from JSON.
//!
//! Every struct denies unknown fields, so a misspelt limit is an error and
//! not a silently ignored default. [`EdgeConfig::from_json_str`] parses and
//! validates in one step.

use nalgebra::Vector3;
use serde::{Deserialize, Serialize};
use shapeservo_protocol::limits::{CONTROL_PERIOD_S, SATURATION_MPS};

use crate::error::RobotError;

/// Axis-aligned box the TCP position must stay in, in the robot base frame
/// (eq. (40) of the paper, with constant bounds).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct WorkspaceBox {
    /// Lower corner (m).
    pub min_m: [f64; 3],
    /// Upper corner (m).
    pub max_m: [f64; 3],
}

impl WorkspaceBox {
    /// Lower corner as a vector.
    pub fn min(&self) -> Vector3<f64> {
        Vector3::from(self.min_m)
    }

    /// Upper corner as a vector.
    pub fn max(&self) -> Vector3<f64> {
        Vector3::from(self.max_m)
    }

    /// Whether `r` lies inside the box, boundary included, with `tol_m` slack.
    pub fn contains(&self, r: &Vector3<f64>, tol_m: f64) -> bool {
        (0..3).all(|i| r[i] >= self.min_m[i] - tol_m && r[i] <= self.max_m[i] + tol_m)
    }

    pub(crate) fn validate(&self) -> Result<(), RobotError> {
        for i in 0..3 {
            let (lo, hi) = (self.min_m[i], self.max_m[i]);
            if !lo.is_finite() || !hi.is_finite() {
                return Err(RobotError::InvalidConfig(format!(
                    "workspace axis {i} has a non-finite bound"
                )));
            }
            if lo >= hi {
                return Err(RobotError::InvalidConfig(format!(
                    "workspace axis {i}: min_m {lo} must be below max_m {hi}"
                )));
            }
        }
        Ok(())
    }
}

/// Limits the [`SafetyGovernor`](crate::SafetyGovernor) enforces regardless
/// of what the planner sends.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SafetyConfig {
    /// Per-axis speed limit `|u_i| ≤ max_speed_mps[i]` (eq. (38); the paper
    /// uses 0.01 m/s).
    pub max_speed_mps: [f64; 3],
    /// Per-axis acceleration limit: `|u_k,i − u_k−1,i| ≤ max_accel_mps2 · tick_period_s`.
    pub max_accel_mps2: f64,
    /// Box the TCP must stay in.
    pub workspace: WorkspaceBox,
    /// If no command is accepted for this long, motion stops.
    pub watchdog_period_s: f64,
    /// Control tick of the edge node; the velocity chosen at a tick is held
    /// for this long (the paper's loop runs at 10 Hz).
    pub tick_period_s: f64,
    /// How late the driver may be, s: a tick's velocity may begin to act up to this
    /// long after the tick, and act up to this long past the tick period when the next
    /// tick is late or missed. The workspace limit keeps the walls out of reach over
    /// that time. 0 (the default) for a driver that applies each velocity at once for
    /// exactly one tick, as the simulated ones do; on a UR arm, the URScript's heartbeat
    /// timeout and its stopping time together, since the script stops a velocity that
    /// is not renewed within the timeout.
    #[serde(default)]
    pub latency_budget_s: f64,
    /// When set, only commands whose sender equals this identity are
    /// accepted; all others are ignored and counted.
    #[serde(default)]
    pub allowed_sender: Option<String>,
}

impl SafetyConfig {
    /// The paper's limits (|u_i| ≤ 0.01 m/s at 10 Hz) with a given box.
    pub fn paper_defaults(workspace: WorkspaceBox) -> Self {
        Self {
            max_speed_mps: [SATURATION_MPS; 3],
            // One tick may go from rest to full speed.
            max_accel_mps2: SATURATION_MPS / CONTROL_PERIOD_S,
            workspace,
            watchdog_period_s: 0.5,
            tick_period_s: CONTROL_PERIOD_S,
            latency_budget_s: 0.0,
            allowed_sender: None,
        }
    }

    /// Checks every value; called by every constructor that takes a config.
    pub fn validate(&self) -> Result<(), RobotError> {
        for (i, v) in self.max_speed_mps.iter().enumerate() {
            if !v.is_finite() || *v <= 0.0 {
                return Err(RobotError::InvalidConfig(format!(
                    "max_speed_mps[{i}] must be finite and > 0, got {v}"
                )));
            }
        }
        positive("max_accel_mps2", self.max_accel_mps2)?;
        positive("watchdog_period_s", self.watchdog_period_s)?;
        positive("tick_period_s", self.tick_period_s)?;
        if !self.latency_budget_s.is_finite() || self.latency_budget_s < 0.0 {
            return Err(RobotError::InvalidConfig(format!(
                "latency_budget_s must be finite and >= 0, got {}",
                self.latency_budget_s
            )));
        }
        self.workspace.validate()?;
        if self.watchdog_period_s < self.tick_period_s {
            return Err(RobotError::InvalidConfig(format!(
                "watchdog_period_s {} is shorter than one tick ({} s); every tick would trip it",
                self.watchdog_period_s, self.tick_period_s
            )));
        }
        if let Some(sender) = &self.allowed_sender
            && sender.trim().is_empty()
        {
            return Err(RobotError::InvalidConfig(
                "allowed_sender is set but empty; omit it to turn access control off".into(),
            ));
        }
        Ok(())
    }

    /// Largest velocity change per tick, per axis (m/s).
    pub fn max_delta_v_mps(&self) -> f64 {
        self.max_accel_mps2 * self.tick_period_s
    }
}

/// How the UR driver behaves when the link drops.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ReconnectPolicy {
    /// Attempts before the driver gives up and stays stopped (0 = never
    /// reconnect: the first disconnect is final).
    pub max_attempts: u32,
    /// Wait before the first attempt (s).
    pub initial_backoff_s: f64,
    /// Cap on the doubling back-off (s).
    pub max_backoff_s: f64,
}

impl Default for ReconnectPolicy {
    fn default() -> Self {
        Self { max_attempts: 10, initial_backoff_s: 0.2, max_backoff_s: 5.0 }
    }
}

fn default_rtde_port() -> u16 {
    crate::rtde::wire::RTDE_PORT
}

fn default_connect_timeout_s() -> f64 {
    2.0
}

fn default_io_timeout_s() -> f64 {
    0.5
}

/// The first of the RTDE input registers the driver writes (UR reserves 0–23 for
/// fieldbus and PLC use; 24–47 are for external RTDE clients).
pub const DEFAULT_INPUT_REGISTER_BASE: usize = 24;
/// The RTDE input registers external clients may use, `FIRST..=LAST`.
pub const EXTERNAL_INPUT_REGISTERS: (usize, usize) = (24, 47);

fn default_input_register_base() -> usize {
    DEFAULT_INPUT_REGISTER_BASE
}

fn default_max_tcp_speed_mps() -> f64 {
    0.25
}

fn default_stalled_reads() -> u32 {
    3
}

/// Connection settings of the Universal Robots RTDE driver.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RtdeConfig {
    /// Controller address (IP or host name).
    pub host: String,
    /// RTDE port, 30004 on every UR controller.
    #[serde(default = "default_rtde_port")]
    pub port: u16,
    /// Output frequency requested in the v2 setup; `None` asks for the
    /// controller's maximum (125 Hz on CB3, 500 Hz on e-Series).
    #[serde(default)]
    pub output_frequency_hz: Option<f64>,
    /// TCP connect timeout (s).
    #[serde(default = "default_connect_timeout_s")]
    pub connect_timeout_s: f64,
    /// Timeout for every read and write, and for each handshake reply (s).
    #[serde(default = "default_io_timeout_s")]
    pub io_timeout_s: f64,
    /// What to do when the link drops.
    #[serde(default)]
    pub reconnect: ReconnectPolicy,
    /// The driver writes the twist to `input_double_register_{b}..{b+5}` and the
    /// mode/heartbeat word to `input_int_register_{b}`, b this base (24–42), and the
    /// controller's program (`shapeservo_edge_robot::rtde::urscript`) must read the same.
    #[serde(default = "default_input_register_base")]
    pub input_register_base: usize,
    /// A TCP that moves farther than this speed × the controller time between two
    /// states (plus 2 mm) has jumped: the driver stops the arm and reports it. Far above
    /// any commanded speed (the program refuses more than 0.05 m/s).
    #[serde(default = "default_max_tcp_speed_mps")]
    pub max_tcp_speed_mps: f64,
    /// Reads in a row whose controller timestamp does not advance before the driver
    /// stops the arm and drops the session (every read waits for a new package).
    #[serde(default = "default_stalled_reads")]
    pub stalled_reads: u32,
}

impl RtdeConfig {
    /// Defaults for a controller at `host`.
    pub fn new(host: impl Into<String>) -> Self {
        Self {
            host: host.into(),
            port: default_rtde_port(),
            output_frequency_hz: None,
            connect_timeout_s: default_connect_timeout_s(),
            io_timeout_s: default_io_timeout_s(),
            reconnect: ReconnectPolicy::default(),
            input_register_base: DEFAULT_INPUT_REGISTER_BASE,
            max_tcp_speed_mps: default_max_tcp_speed_mps(),
            stalled_reads: default_stalled_reads(),
        }
    }

    /// Checks every value.
    pub fn validate(&self) -> Result<(), RobotError> {
        if self.host.trim().is_empty() {
            return Err(RobotError::InvalidConfig("rtde host is empty".into()));
        }
        if self.port == 0 {
            return Err(RobotError::InvalidConfig("rtde port 0 is not connectable".into()));
        }
        if let Some(f) = self.output_frequency_hz
            && (!f.is_finite() || !(1.0..=500.0).contains(&f))
        {
            return Err(RobotError::InvalidConfig(format!(
                "output_frequency_hz must be within 1..=500 Hz, got {f}"
            )));
        }
        let (first, last) = EXTERNAL_INPUT_REGISTERS;
        if self.input_register_base < first || self.input_register_base + 5 > last {
            return Err(RobotError::InvalidConfig(format!(
                "input_register_base {} must be within {first}..={}: the driver writes registers base..base+5, \
                 and UR keeps {first}..={last} for external RTDE clients (0..{first} are for fieldbus and PLC use)",
                self.input_register_base,
                last - 5
            )));
        }
        positive("connect_timeout_s", self.connect_timeout_s)?;
        positive("io_timeout_s", self.io_timeout_s)?;
        positive("max_tcp_speed_mps", self.max_tcp_speed_mps)?;
        if self.stalled_reads == 0 {
            return Err(RobotError::InvalidConfig("stalled_reads must be at least 1".into()));
        }
        positive("reconnect.initial_backoff_s", self.reconnect.initial_backoff_s)?;
        positive("reconnect.max_backoff_s", self.reconnect.max_backoff_s)?;
        if self.reconnect.max_backoff_s < self.reconnect.initial_backoff_s {
            return Err(RobotError::InvalidConfig(
                "reconnect.max_backoff_s is below reconnect.initial_backoff_s".into(),
            ));
        }
        Ok(())
    }
}

/// Which robot the edge drives.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum DriverConfig {
    /// An ideal point end effector integrating r += u·dt (tests, dry runs).
    Kinematic {
        /// Start position (m).
        initial_position_m: [f64; 3],
    },
    /// A Universal Robots arm over RTDE.
    UrRtde(RtdeConfig),
    /// The gripper of a `shapeservo-sim` world. The scenario comes from
    /// `scenario_file` (a sim `Scenario` JSON file), or else the sim's
    /// default scenario for `object`; the node's `--scenario` flag overrides
    /// both.
    Sim {
        /// Path of a scenario JSON file.
        #[serde(default)]
        scenario_file: Option<std::path::PathBuf>,
        /// Object whose default scenario is used when no file is given.
        #[serde(default)]
        object: Option<shapeservo_sim::ObjectKind>,
    },
}

/// The robot edge node's whole configuration file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EdgeConfig {
    /// Safety limits.
    pub safety: SafetyConfig,
    /// Driver selection and settings.
    pub driver: DriverConfig,
}

impl EdgeConfig {
    /// Parses JSON and validates it.
    pub fn from_json_str(text: &str) -> Result<Self, RobotError> {
        let config: Self = serde_json::from_str(text)?;
        config.validate()?;
        Ok(config)
    }

    /// Checks every value of every part.
    pub fn validate(&self) -> Result<(), RobotError> {
        self.safety.validate()?;
        match &self.driver {
            DriverConfig::Kinematic { initial_position_m } => {
                let r = Vector3::from(*initial_position_m);
                if !r.iter().all(|v| v.is_finite()) {
                    return Err(RobotError::InvalidConfig(
                        "initial_position_m must be finite".into(),
                    ));
                }
                if !self.safety.workspace.contains(&r, 0.0) {
                    return Err(RobotError::InvalidConfig(
                        "initial_position_m lies outside the workspace".into(),
                    ));
                }
                Ok(())
            }
            DriverConfig::UrRtde(rtde) => rtde.validate(),
            // Whether a scenario is given at all is checked where the driver is
            // built, because the command line may supply it.
            DriverConfig::Sim { .. } => Ok(()),
        }
    }
}

fn positive(name: &str, v: f64) -> Result<(), RobotError> {
    if v.is_finite() && v > 0.0 {
        Ok(())
    } else {
        Err(RobotError::InvalidConfig(format!("{name} must be finite and > 0, got {v}")))
    }
}
