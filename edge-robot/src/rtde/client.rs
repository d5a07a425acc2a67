//! A synchronous RTDE client over `std::net`: handshake, output stream,
//! input writes. Every read and write is bounded by the configured timeout.

use std::io::{ErrorKind, Read, Write};
use std::net::{SocketAddr, TcpStream, ToSocketAddrs};
use std::time::{Duration, Instant};

use nalgebra::Vector3;

use super::wire::{
    self, ControllerVersion, FieldType, FieldValue, Package, PackageBuffer, Recipe, TextLevel,
    TextMessage,
};
use crate::config::RtdeConfig;
use crate::error::RobotError;

/// Outputs the driver subscribes to, in recipe order.
pub const OUTPUT_NAMES: [&str; 5] =
    ["timestamp", "actual_TCP_pose", "robot_mode", "safety_mode", "runtime_state"];
/// Types the controller must report for [`OUTPUT_NAMES`].
pub const OUTPUT_TYPES: [FieldType; 5] = [
    FieldType::Double,
    FieldType::Vector6d,
    FieldType::Int32,
    FieldType::Int32,
    FieldType::Uint32,
];
/// Inputs the driver writes from register `base` on: a speedl twist (linear xyz,
/// angular xyz) in `input_double_register_{base}..{base+5}` and the mode/heartbeat word
/// in `input_int_register_{base}`, which the program of [`super::urscript`] reads.
pub fn input_names(base: usize) -> [String; 7] {
    std::array::from_fn(|i| {
        if i < 6 { format!("input_double_register_{}", base + i) } else { format!("input_int_register_{base}") }
    })
}
/// Types of [`input_names`].
pub const INPUT_TYPES: [FieldType; 7] = [
    FieldType::Double,
    FieldType::Double,
    FieldType::Double,
    FieldType::Double,
    FieldType::Double,
    FieldType::Double,
    FieldType::Int32,
];

/// Most bytes one drain reads: 1 s of a 500 Hz stream of this recipe is about
/// 33 kB, so this is far above any honest backlog.
const MAX_DRAIN_BYTES: usize = 256 * 1024;

/// RTDE `robot_mode` value for a running arm.
pub const ROBOT_MODE_RUNNING: i32 = 7;
/// RTDE `safety_mode` value for normal operation.
pub const SAFETY_MODE_NORMAL: i32 = 1;
/// RTDE `runtime_state` value for a playing program.
pub const RUNTIME_STATE_PLAYING: u32 = 2;

/// One decoded output data package.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct UrState {
    /// Controller time since start (s).
    pub timestamp_s: f64,
    /// TCP pose: x, y, z (m) and rotation vector (rad), base frame.
    pub tcp_pose: [f64; 6],
    /// `robot_mode`.
    pub robot_mode: i32,
    /// `safety_mode`.
    pub safety_mode: i32,
    /// `runtime_state`.
    pub runtime_state: u32,
}

impl UrState {
    /// TCP position (m).
    pub fn position_m(&self) -> Vector3<f64> {
        Vector3::new(self.tcp_pose[0], self.tcp_pose[1], self.tcp_pose[2])
    }

    /// Whether the controller is in a state where speedl may be commanded.
    pub fn ready_to_move(&self) -> bool {
        self.robot_mode == ROBOT_MODE_RUNNING
            && self.safety_mode == SAFETY_MODE_NORMAL
            && self.runtime_state == RUNTIME_STATE_PLAYING
    }

    fn from_values(values: &[FieldValue]) -> Result<Self, RobotError> {
        match values {
            [
                FieldValue::Double(t),
                FieldValue::Vector6d(pose),
                FieldValue::Int32(robot_mode),
                FieldValue::Int32(safety_mode),
                FieldValue::Uint32(runtime_state),
            ] => {
                if !t.is_finite() || !pose.iter().all(|v| v.is_finite()) {
                    return Err(RobotError::Malformed(
                        "data package holds a non-finite timestamp or TCP pose".into(),
                    ));
                }
                Ok(Self {
                    timestamp_s: *t,
                    tcp_pose: *pose,
                    robot_mode: *robot_mode,
                    safety_mode: *safety_mode,
                    runtime_state: *runtime_state,
                })
            }
            _ => Err(RobotError::Malformed("data package does not match the output recipe".into())),
        }
    }
}

/// An RTDE session that has completed the handshake and is streaming.
#[derive(Debug)]
pub struct RtdeClient {
    stream: TcpStream,
    buffer: PackageBuffer,
    io_timeout: Duration,
    controller: ControllerVersion,
    frequency_hz: f64,
    outputs: Recipe,
    inputs: Recipe,
    latest: Option<UrState>,
    data_packages: u64,
    /// An observer sets up no inputs and writes no register.
    observer: bool,
    /// Every state decoded since the last [`RtdeClient::take_states`], kept by observers.
    states: Vec<UrState>,
}

impl RtdeClient {
    /// Connects to `config.host:config.port` and runs the whole handshake:
    /// protocol v2, controller version, output setup at the requested (or
    /// maximum) frequency, input setup, start.
    pub fn connect(config: &RtdeConfig) -> Result<Self, RobotError> {
        Self::open(config, false)
    }

    /// Connects as an observer: the outputs only, with no input recipe, so the session
    /// writes no register and leaves the input registers to another client (the robot
    /// edge, or none while the arm is in freedrive). Every decoded state is kept for
    /// [`RtdeClient::take_states`].
    pub fn connect_observer(config: &RtdeConfig) -> Result<Self, RobotError> {
        Self::open(config, true)
    }

    fn open(config: &RtdeConfig, observer: bool) -> Result<Self, RobotError> {
        config.validate()?;
        let addrs: Vec<SocketAddr> = (config.host.as_str(), config.port)
            .to_socket_addrs()
            .map_err(|e| RobotError::io("resolving the controller address", e))?
            .collect();
        let connect_timeout = Duration::from_secs_f64(config.connect_timeout_s);
        let mut last_error = None;
        for addr in addrs {
            match TcpStream::connect_timeout(&addr, connect_timeout) {
                Ok(stream) => return Self::handshake(stream, config, observer),
                Err(e) => last_error = Some(e),
            }
        }
        Err(match last_error {
            Some(e) => RobotError::io("connecting to the controller", e),
            None => RobotError::InvalidConfig(format!("{} resolves to no address", config.host)),
        })
    }

    fn handshake(stream: TcpStream, config: &RtdeConfig, observer: bool) -> Result<Self, RobotError> {
        let io_timeout = Duration::from_secs_f64(config.io_timeout_s);
        stream.set_nodelay(true).map_err(|e| RobotError::io("setting TCP_NODELAY", e))?;
        stream
            .set_write_timeout(Some(io_timeout))
            .map_err(|e| RobotError::io("setting the write timeout", e))?;
        let mut client = Self {
            stream,
            buffer: PackageBuffer::new(),
            io_timeout,
            controller: ControllerVersion { major: 0, minor: 0, bugfix: 0, build: 0 },
            frequency_hz: 0.0,
            outputs: Recipe { id: 0, names: Vec::new(), types: Vec::new() },
            inputs: Recipe { id: 0, names: Vec::new(), types: Vec::new() },
            latest: None,
            data_packages: 0,
            observer,
            states: Vec::new(),
        };

        let reply = client.request(
            wire::REQUEST_PROTOCOL_VERSION,
            &wire::PROTOCOL_VERSION.to_be_bytes(),
            "negotiating the protocol version",
        )?;
        if !wire::decode_accepted(&reply, "protocol version reply")? {
            return Err(RobotError::Protocol(format!(
                "controller refused RTDE protocol version {}",
                wire::PROTOCOL_VERSION
            )));
        }

        let reply =
            client.request(wire::GET_URCONTROL_VERSION, &[], "querying the controller version")?;
        client.controller = ControllerVersion::decode(&reply)?;
        let max_hz = client.controller.max_frequency_hz();
        let frequency_hz = config.output_frequency_hz.unwrap_or(max_hz);
        if frequency_hz > max_hz {
            return Err(RobotError::InvalidConfig(format!(
                "output_frequency_hz {frequency_hz} exceeds the {max_hz} Hz of controller {}",
                client.controller
            )));
        }
        client.frequency_hz = frequency_hz;

        let reply = client.request(
            wire::CONTROL_PACKAGE_SETUP_OUTPUTS,
            &wire::encode_setup_outputs(frequency_hz, &OUTPUT_NAMES),
            "setting up outputs",
        )?;
        client.outputs = recipe_from_reply(&reply, &OUTPUT_NAMES, &OUTPUT_TYPES, "output")?;

        if !observer {
            let input_names = input_names(config.input_register_base);
            let input_refs: Vec<&str> = input_names.iter().map(String::as_str).collect();
            let reply = client.request(
                wire::CONTROL_PACKAGE_SETUP_INPUTS,
                &wire::encode_setup_inputs(&input_refs),
                "setting up inputs",
            )?;
            client.inputs = recipe_from_reply(&reply, &input_refs, &INPUT_TYPES, "input")?;
        }

        let reply = client.request(wire::CONTROL_PACKAGE_START, &[], "starting the stream")?;
        if !wire::decode_accepted(&reply, "start reply")? {
            return Err(RobotError::Protocol("controller refused to start the stream".into()));
        }
        // Registers keep their last value across sessions, so the first input
        // of every session is "stop" (mode 0, zero twist): a reconnect never
        // resumes the velocity of the session that died.
        if !observer {
            client.send_inputs(&Vector3::zeros(), 0)?;
        }
        tracing::info!(controller = %client.controller, frequency_hz, observer, "RTDE stream started");
        Ok(client)
    }

    /// The controller's software version.
    pub fn controller_version(&self) -> ControllerVersion {
        self.controller
    }

    /// Output frequency in use (Hz).
    pub fn frequency_hz(&self) -> f64 {
        self.frequency_hz
    }

    /// Output data packages received so far.
    pub fn data_packages(&self) -> u64 {
        self.data_packages
    }

    /// Latest state received, if any.
    pub fn latest(&self) -> Option<UrState> {
        self.latest
    }

    /// An observer's states received since the last call, oldest first (empty for a
    /// session that writes inputs, which keeps only the latest).
    pub fn take_states(&mut self) -> Vec<UrState> {
        std::mem::take(&mut self.states)
    }

    /// Waits (up to the I/O timeout) for at least one new data package, then
    /// drains whatever else has arrived and returns the newest state. The
    /// controller streams faster than the edge ticks, so without draining the
    /// state would lag further behind every tick.
    pub fn receive_latest(&mut self) -> Result<UrState, RobotError> {
        let before = self.data_packages;
        let deadline = Instant::now() + self.io_timeout;
        while self.data_packages == before {
            let package = self.next_package(deadline, "waiting for a data package")?;
            self.handle_streaming_package(package)?;
        }
        self.drain_available()?;
        self.latest.ok_or(RobotError::Protocol("no data package decoded".into()))
    }

    fn drain_available(&mut self) -> Result<(), RobotError> {
        self.stream
            .set_nonblocking(true)
            .map_err(|e| RobotError::io("switching to non-blocking reads", e))?;
        let result = self.read_available();
        self.stream
            .set_nonblocking(false)
            .map_err(|e| RobotError::io("switching back to blocking reads", e))?;
        result?;
        while let Some(package) = self.buffer.next_package()? {
            self.handle_streaming_package(package)?;
        }
        Ok(())
    }

    fn read_available(&mut self) -> Result<(), RobotError> {
        let mut chunk = [0u8; 4096];
        let mut total = 0usize;
        loop {
            if total >= MAX_DRAIN_BYTES {
                // A peer that sends faster than it could possibly be read must
                // not keep the tick in this loop; the rest waits for next tick.
                return Ok(());
            }
            match self.stream.read(&mut chunk) {
                Ok(0) => return Err(RobotError::ConnectionClosed("reading the data stream")),
                Ok(n) => {
                    total += n;
                    self.buffer.push(&chunk[..n]);
                }
                Err(e) if e.kind() == ErrorKind::WouldBlock => return Ok(()),
                Err(e) if e.kind() == ErrorKind::Interrupted => continue,
                Err(e) => return Err(RobotError::io("reading the data stream", e)),
            }
        }
    }

    fn handle_streaming_package(&mut self, package: Package) -> Result<(), RobotError> {
        match package.kind {
            wire::DATA_PACKAGE => {
                let values = self.outputs.decode_data(&package.payload)?;
                let state = UrState::from_values(&values)?;
                // The controller stamps its packages with its own monotonic clock: one
                // stamped before its predecessor is not a state of this stream.
                if let Some(previous) = self.latest
                    && state.timestamp_s < previous.timestamp_s
                {
                    return Err(RobotError::Protocol(format!(
                        "data package out of order: stamped {:.3} s, after one stamped {:.3} s",
                        state.timestamp_s, previous.timestamp_s
                    )));
                }
                self.latest = Some(state);
                if self.observer {
                    self.states.push(state);
                }
                self.data_packages += 1;
                Ok(())
            }
            wire::TEXT_MESSAGE => self.log_text(&package.payload),
            // A pause reply or stray handshake reply is well-formed but not
            // expected while streaming; the controller never sends one
            // unprompted, so treat it as a broken session.
            other => Err(unexpected(other, "streaming")),
        }
    }

    /// Writes the speedl twist registers and the mode/heartbeat word.
    pub fn send_inputs(&mut self, linear_mps: &Vector3<f64>, mode: i32) -> Result<(), RobotError> {
        if self.observer {
            return Err(RobotError::Protocol("an observer session writes no input register".into()));
        }
        if !linear_mps.iter().all(|v| v.is_finite()) {
            return Err(RobotError::NonFinite("RTDE input velocity"));
        }
        let values = [
            FieldValue::Double(linear_mps.x),
            FieldValue::Double(linear_mps.y),
            FieldValue::Double(linear_mps.z),
            FieldValue::Double(0.0),
            FieldValue::Double(0.0),
            FieldValue::Double(0.0),
            FieldValue::Int32(mode),
        ];
        let payload = self.inputs.encode_data(&values)?;
        self.write_package(wire::DATA_PACKAGE, &payload, "writing inputs")
    }

    /// Sends `RTDE_CONTROL_PACKAGE_PAUSE` and waits for its reply, skipping
    /// data packages still in flight.
    pub fn pause(&mut self) -> Result<(), RobotError> {
        self.write_package(wire::CONTROL_PACKAGE_PAUSE, &[], "pausing the stream")?;
        let deadline = Instant::now() + self.io_timeout;
        loop {
            let package = self.next_package(deadline, "waiting for the pause reply")?;
            match package.kind {
                wire::CONTROL_PACKAGE_PAUSE => {
                    return if wire::decode_accepted(&package.payload, "pause reply")? {
                        Ok(())
                    } else {
                        Err(RobotError::Protocol("controller refused to pause".into()))
                    };
                }
                _ => self.handle_streaming_package(package)?,
            }
        }
    }

    fn request(&mut self, kind: u8, payload: &[u8], what: &'static str) -> Result<Vec<u8>, RobotError> {
        self.write_package(kind, payload, what)?;
        let deadline = Instant::now() + self.io_timeout;
        loop {
            let package = self.next_package(deadline, what)?;
            if package.kind == kind {
                return Ok(package.payload);
            }
            if package.kind == wire::TEXT_MESSAGE {
                self.log_text(&package.payload)?;
                continue;
            }
            return Err(unexpected(package.kind, what));
        }
    }

    fn log_text(&mut self, payload: &[u8]) -> Result<(), RobotError> {
        let text = TextMessage::decode(payload)?;
        match text.level {
            TextLevel::Exception | TextLevel::Error => {
                tracing::error!(source = %text.source, message = %text.message, "controller message")
            }
            TextLevel::Warning => {
                tracing::warn!(source = %text.source, message = %text.message, "controller message")
            }
            TextLevel::Info => {
                tracing::info!(source = %text.source, message = %text.message, "controller message")
            }
        }
        Ok(())
    }

    fn write_package(&mut self, kind: u8, payload: &[u8], what: &'static str) -> Result<(), RobotError> {
        let bytes = wire::encode_package(kind, payload)?;
        self.stream.write_all(&bytes).map_err(|e| classify(e, what))
    }

    fn next_package(&mut self, deadline: Instant, what: &'static str) -> Result<Package, RobotError> {
        let mut chunk = [0u8; 4096];
        loop {
            if let Some(p) = self.buffer.next_package()? {
                return Ok(p);
            }
            let now = Instant::now();
            if now >= deadline {
                return Err(if self.buffer.pending_len() > 0 {
                    RobotError::Malformed(format!(
                        "truncated package: {} bytes of an incomplete package while {what}",
                        self.buffer.pending_len()
                    ))
                } else {
                    RobotError::Timeout(what)
                });
            }
            self.stream
                .set_read_timeout(Some(deadline - now))
                .map_err(|e| RobotError::io("setting the read timeout", e))?;
            match self.stream.read(&mut chunk) {
                Ok(0) => {
                    return Err(if self.buffer.pending_len() > 0 {
                        RobotError::Malformed(format!(
                            "truncated package: connection closed with {} bytes of it received while {what}",
                            self.buffer.pending_len()
                        ))
                    } else {
                        RobotError::ConnectionClosed(what)
                    });
                }
                Ok(n) => self.buffer.push(&chunk[..n]),
                Err(e) if e.kind() == ErrorKind::Interrupted => {}
                Err(e) if matches!(e.kind(), ErrorKind::WouldBlock | ErrorKind::TimedOut) => {}
                Err(e) => return Err(RobotError::io(what, e)),
            }
        }
    }
}

impl Drop for RtdeClient {
    fn drop(&mut self) {
        // Best effort: leave the registers at "stop" so the controller-side
        // program halts even before its own heartbeat check fires.
        if self.observer {
            return;
        }
        if let Err(e) = self.send_inputs(&Vector3::zeros(), 0) {
            tracing::debug!(error = %e, "could not zero RTDE inputs on close");
        }
    }
}

fn classify(e: std::io::Error, what: &'static str) -> RobotError {
    match e.kind() {
        ErrorKind::WouldBlock | ErrorKind::TimedOut => RobotError::Timeout(what),
        ErrorKind::BrokenPipe | ErrorKind::ConnectionReset | ErrorKind::ConnectionAborted => {
            RobotError::ConnectionClosed(what)
        }
        _ => RobotError::io(what, e),
    }
}

fn unexpected(kind: u8, what: &'static str) -> RobotError {
    if wire::is_known_type(kind) {
        RobotError::Protocol(format!("unexpected package type '{}' while {what}", kind as char))
    } else {
        RobotError::Malformed(format!("unknown package type {kind} while {what}"))
    }
}

fn recipe_from_reply(
    reply: &[u8],
    names: &[&str],
    expected: &[FieldType],
    which: &'static str,
) -> Result<Recipe, RobotError> {
    let (id, types) = wire::decode_setup_reply(reply)?;
    if types.len() != names.len() {
        return Err(RobotError::Malformed(format!(
            "{which} setup reply lists {} types for {} variables",
            types.len(),
            names.len()
        )));
    }
    let mut parsed = Vec::with_capacity(types.len());
    for ((name, type_name), want) in names.iter().zip(&types).zip(expected) {
        match FieldType::from_name(type_name) {
            Some(t) if t == *want => parsed.push(t),
            Some(t) => {
                return Err(RobotError::Protocol(format!(
                    "{which} {name} has type {}, expected {}",
                    t.name(),
                    want.name()
                )));
            }
            None => {
                return Err(RobotError::Protocol(format!(
                    "controller answered {type_name} for {which} {name}"
                )));
            }
        }
    }
    Ok(Recipe { id, names: names.iter().map(|s| (*s).to_owned()).collect(), types: parsed })
}
