//! The URScript program the controller runs for [`super::driver`]: generated from
//! `urscript/shapeservo_speedl.script.in` with the driver's register base and the
//! program's limits, so that the registers the driver writes and the ones the program
//! reads cannot drift apart. `urscript/shapeservo_speedl.script` is the program for the
//! default settings.

use crate::config::{RtdeConfig, DEFAULT_INPUT_REGISTER_BASE};
use crate::error::RobotError;

const TEMPLATE: &str = include_str!("../../urscript/shapeservo_speedl.script.in");

/// What the program is generated with.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ProgramSettings {
    /// The driver's `input_register_base`.
    pub input_register_base: usize,
    /// The longest the heartbeat may stay unchanged before the arm stops, s.
    pub heartbeat_timeout_s: f64,
    /// Per-axis speed above which the program refuses a command, m/s.
    pub max_speed_mps: f64,
    /// Tool acceleration of speedl and stopl, m/s².
    pub acceleration_mps2: f64,
    /// The controller's RTDE watchdog: the least writes per second of the heartbeat
    /// register before it stops the program.
    pub watchdog_min_hz: f64,
}

impl ProgramSettings {
    /// The program for a robot edge's configuration: its register base, its speed limit,
    /// and a heartbeat timeout of three of its ticks. `None` where the node drives no UR.
    pub fn for_node(config: &crate::node::NodeConfig) -> Option<(String, Self)> {
        let crate::config::DriverConfig::UrRtde(rtde) = &config.driver else { return None };
        let settings = Self {
            input_register_base: rtde.input_register_base,
            // Whole milliseconds, so that the program reads as written.
            heartbeat_timeout_s: (3000.0 * config.safety.tick_period_s).round() / 1000.0,
            max_speed_mps: config.safety.max_speed_mps.iter().copied().fold(0.0, f64::max),
            ..Self::default()
        };
        Some((rtde.host.clone(), settings))
    }
}

impl Default for ProgramSettings {
    fn default() -> Self {
        Self {
            input_register_base: DEFAULT_INPUT_REGISTER_BASE,
            // Three edge ticks at 10 Hz.
            heartbeat_timeout_s: 0.3,
            max_speed_mps: 0.05,
            acceleration_mps2: 0.25,
            watchdog_min_hz: 5.0,
        }
    }
}

impl ProgramSettings {
    /// The defaults with the register base of `config`.
    pub fn for_driver(config: &RtdeConfig) -> Self {
        Self { input_register_base: config.input_register_base, ..Self::default() }
    }
}

/// The program's text for `settings`.
pub fn speedl_program(settings: &ProgramSettings) -> Result<String, RobotError> {
    let mut probe = RtdeConfig::new("controller");
    probe.input_register_base = settings.input_register_base;
    probe.validate()?;
    for (name, v) in [
        ("heartbeat_timeout_s", settings.heartbeat_timeout_s),
        ("max_speed_mps", settings.max_speed_mps),
        ("acceleration_mps2", settings.acceleration_mps2),
        ("watchdog_min_hz", settings.watchdog_min_hz),
    ] {
        if !(v.is_finite() && v > 0.0) {
            return Err(RobotError::InvalidConfig(format!("the URScript program's {name} must be positive, got {v}")));
        }
    }
    let b = settings.input_register_base;
    let mut text = TEMPLATE.to_owned();
    for i in 0..6 {
        text = text.replace(&format!("{{{{D{i}}}}}"), &(b + i).to_string());
    }
    // `{:?}` keeps a decimal point on whole numbers (URScript reads 5 as an integer).
    for (key, value) in [
        ("INT", b.to_string()),
        ("HEARTBEAT_TIMEOUT_S", format!("{:?}", settings.heartbeat_timeout_s)),
        ("MAX_SPEED_MPS", format!("{:?}", settings.max_speed_mps)),
        ("ACCELERATION_MPS2", format!("{:?}", settings.acceleration_mps2)),
        ("WATCHDOG_HZ", format!("{:?}", settings.watchdog_min_hz)),
    ] {
        text = text.replace(&format!("{{{{{key}}}}}"), &value);
    }
    Ok(text)
}
