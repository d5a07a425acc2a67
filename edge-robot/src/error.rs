//! The crate's one error type.

use thiserror::Error;

/// Everything that can go wrong in the robot edge: bad configuration, a
/// driver that cannot reach or talk to its robot, or a robot that is not in a
/// state to move.
#[derive(Debug, Error)]
pub enum RobotError {
    /// A configuration value is out of range or inconsistent.
    #[error("invalid config: {0}")]
    InvalidConfig(String),

    /// A configuration file could not be parsed (syntax, unknown field, type).
    #[error("config could not be parsed: {0}")]
    ConfigParse(#[from] serde_json::Error),

    /// A socket operation failed.
    #[error("I/O error while {context}: {source}")]
    Io {
        /// What the driver was doing.
        context: &'static str,
        /// The operating system's error.
        #[source]
        source: std::io::Error,
    },

    /// No answer arrived in time.
    #[error("timed out while {0}")]
    Timeout(&'static str),

    /// The peer closed the connection.
    #[error("connection closed by the peer while {0}")]
    ConnectionClosed(&'static str),

    /// Bytes that do not form a valid RTDE package (bad size, truncated
    /// field, wrong recipe, non-finite value).
    #[error("malformed RTDE package: {0}")]
    Malformed(String),

    /// A well-formed package that breaks the protocol's sequence, or a
    /// request the controller refused.
    #[error("RTDE protocol error: {0}")]
    Protocol(String),

    /// The driver has no link to the robot right now; it is waiting to
    /// reconnect.
    #[error("robot link is down (reconnect attempt {attempts} scheduled)")]
    Disconnected {
        /// Failed reconnect attempts so far.
        attempts: u32,
    },

    /// The driver gave up reconnecting and stays stopped until reset.
    #[error("robot link failed permanently after {attempts} reconnect attempts")]
    LinkFailed {
        /// Reconnect attempts made.
        attempts: u32,
    },

    /// The controller reports a mode in which motion must not be commanded.
    #[error(
        "robot not ready: robot_mode {robot_mode}, safety_mode {safety_mode}, runtime_state {runtime_state}"
    )]
    RobotNotReady {
        /// RTDE `robot_mode` (7 = running).
        robot_mode: i32,
        /// RTDE `safety_mode` (1 = normal).
        safety_mode: i32,
        /// RTDE `runtime_state` (2 = playing).
        runtime_state: u32,
    },

    /// The controller's timestamp did not advance over several reads, each of which
    /// waited for a new data package: its state is frozen or replayed.
    #[error("controller clock stalled at {timestamp_s} s over {reads} reads; stopping")]
    ControllerStalled {
        /// The timestamp that stopped advancing (s since the controller started).
        timestamp_s: f64,
        /// Consecutive reads it stayed there.
        reads: u32,
    },

    /// The TCP moved farther between two controller states than the arm can.
    #[error("TCP pose jumped {jump_m} m in {dt_s} s of controller time (at most {limit_m} m); stopping")]
    PoseJump {
        jump_m: f64,
        dt_s: f64,
        limit_m: f64,
    },

    /// The simulated world refused a step (non-converged solve, bad input).
    #[error("simulated world: {0}")]
    Sim(#[from] shapeservo_sim::SimError),

    /// A driver was asked to move with a non-finite velocity or time step.
    #[error("non-finite value in {0}")]
    NonFinite(&'static str),

    /// A file named in the configuration could not be read.
    #[error("cannot read {path}: {source}")]
    ReadFile {
        /// The file.
        path: std::path::PathBuf,
        /// The operating system's error.
        #[source]
        source: std::io::Error,
    },

    /// Zenoh refused an operation (declare, put, liveliness).
    #[error("zenoh: {0}")]
    Transport(String),

    /// A key expression could not be built.
    #[error(transparent)]
    Key(#[from] shapeservo_protocol::keys::KeyError),

    /// A message could not be encoded (it would not pass the peer's checks).
    #[error(transparent)]
    Encode(#[from] shapeservo_protocol::EncodeError),

    /// A blocking driver call could not be run or panicked.
    #[error("driver task failed: {0}")]
    Task(String),
}

impl RobotError {
    pub(crate) fn io(context: &'static str, source: std::io::Error) -> Self {
        RobotError::Io { context, source }
    }
}
