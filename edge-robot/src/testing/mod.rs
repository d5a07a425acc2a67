//! A protocol-level RTDE server for tests (feature `testing`).
//!
//! It speaks RTDE v2 through its own codec ([`controller_wire`]), written from
//! UR's RTDE guide apart from the client's [`crate::rtde::wire`], so that the two
//! meet only on the socket and an encoding mistake on either side shows. It plays
//! a CB3 (125 Hz) or e-Series (500 Hz) controller, emulates the
//! `urscript/shapeservo_speedl.script` program on a kinematic TCP, and can
//! misbehave on purpose: refuse the handshake, send malformed or truncated
//! packages, stall, or drop the connection mid-stream. It binds
//! `127.0.0.1:0` only, and every socket operation it makes has a timeout.

use std::collections::HashMap;
use std::io::{ErrorKind, Read, Write};
use std::net::{SocketAddr, TcpListener, TcpStream};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use crate::config::{ReconnectPolicy, RtdeConfig};

pub mod controller_wire;

use controller_wire::{Deframer, Written, package_type as kind};

/// `robot_mode` ROBOT_MODE_RUNNING, from the guide's list of robot modes.
const ROBOT_MODE_RUNNING: i32 = 7;
/// `safety_mode` SAFETY_MODE_NORMAL.
const SAFETY_MODE_NORMAL: i32 = 1;
/// `runtime_state` PLAYING.
const RUNTIME_STATE_PLAYING: u32 = 2;

/// Which controller generation the server plays.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ControllerModel {
    /// CB3 / CB3.1, software 3.x, RTDE at up to 125 Hz.
    Cb3,
    /// e-Series, software 5.x, RTDE at up to 500 Hz.
    ESeries,
}

impl ControllerModel {
    /// The version the server reports: major, minor, bugfix, build.
    pub fn version(self) -> [u32; 4] {
        match self {
            ControllerModel::Cb3 => [3, 15, 8, 106339],
            ControllerModel::ESeries => [5, 11, 6, 108949],
        }
    }

    /// The highest output frequency the controller streams at (Hz): 125 on a CB3,
    /// 500 on an e-Series.
    pub fn max_frequency_hz(self) -> f64 {
        match self {
            ControllerModel::Cb3 => 125.0,
            ControllerModel::ESeries => 500.0,
        }
    }
}

/// A misbehaviour during the handshake.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum HandshakeFault {
    /// Answer 0 to the protocol version request.
    RejectProtocolVersion,
    /// Answer the controller version with 15 bytes instead of 16.
    TruncatedVersionReply,
    /// Answer `NOT_FOUND` for `actual_TCP_pose`.
    MissingOutput,
    /// Answer `IN_USE` for the input registers (another client holds them).
    InputsInUse,
    /// Answer 0 to the start request.
    RejectStart,
    /// Never answer the output setup.
    SilentOnSetup,
    /// Answer the output setup with a package of the input setup's type.
    WrongReplyType,
    /// Send a data package before the reply to the start request.
    DataBeforeStartReply,
}

/// A misbehaviour once streaming, triggered after `after` data packages.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StreamFault {
    /// Close the socket.
    Disconnect,
    /// Send a header announcing 40 more bytes than follow, then close.
    Truncate,
    /// Send a package whose size field (2) is below the header length.
    BadSize,
    /// Send a data package with a recipe id that was never set up.
    WrongRecipe,
    /// Send a data package that stops in the middle of a field.
    ShortData,
    /// Send a package of an undocumented type.
    UnknownType,
    /// Send a data package whose TCP pose contains NaN.
    NanPose,
    /// Send 64 bytes of garbage.
    Garbage,
    /// Stop sending data but keep the socket open.
    Stall,
    /// Send valid data packages as fast as the socket takes them.
    Flood,
    /// Send a well-formed start reply nobody asked for.
    UnpromptedReply,
    /// Keep streaming valid packages, with the controller timestamp frozen.
    FrozenClock,
    /// Keep streaming valid packages, the TCP reported 0.1 m off in x from then on.
    PoseJump,
    /// Send a valid data package stamped 10 ms before the previous one.
    OutOfOrder,
}

/// What one connection (session) of the server does.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct SessionPlan {
    /// Handshake misbehaviour, if any.
    pub handshake: Option<HandshakeFault>,
    /// Stream misbehaviour and the number of good data packages before it.
    pub stream: Option<(StreamFault, u64)>,
}

/// Server settings.
#[derive(Debug, Clone)]
pub struct TestServerConfig {
    /// Controller generation.
    pub model: ControllerModel,
    /// TCP position at start (m).
    pub initial_tcp_m: [f64; 3],
    /// Plans for the first sessions, in connection order; later sessions are
    /// well-behaved.
    pub sessions: Vec<SessionPlan>,
    /// The emulated URScript program's heartbeat timeout (s).
    pub heartbeat_timeout_s: f64,
    /// The first input register the emulated program reads (the driver's
    /// `input_register_base`).
    pub input_register_base: usize,
}

impl TestServerConfig {
    /// A well-behaved controller of `model` with the TCP at `initial_tcp_m`.
    pub fn new(model: ControllerModel, initial_tcp_m: [f64; 3]) -> Self {
        Self {
            model,
            initial_tcp_m,
            sessions: Vec::new(),
            heartbeat_timeout_s: 0.3,
            input_register_base: crate::config::DEFAULT_INPUT_REGISTER_BASE,
        }
    }
}

/// What the server has seen, for assertions.
#[derive(Debug, Clone, PartialEq)]
pub struct ServerSnapshot {
    /// Connections accepted.
    pub connections: u32,
    /// Sessions that completed the handshake and started.
    pub started_sessions: u32,
    /// Current emulated TCP position (m).
    pub tcp_m: [f64; 3],
    /// Input data packages received over all sessions.
    pub inputs_received: u64,
    /// First input (linear velocity, mode word) of each session that sent one.
    pub first_inputs: Vec<([f64; 3], i32)>,
    /// Latest input (linear velocity, mode word).
    pub last_input: Option<([f64; 3], i32)>,
    /// Output data packages sent over all sessions.
    pub data_packages_sent: u64,
    /// Stream faults of the session plans injected so far.
    pub faults_injected: u32,
    /// Output frequency requested in the latest output setup (Hz).
    pub requested_frequency_hz: Option<f64>,
    /// Protocol violations by the client, as text.
    pub client_errors: Vec<String>,
    /// Whether the emulated program is moving the TCP now.
    pub moving: bool,
}

#[derive(Debug)]
struct Shared {
    snapshot: ServerSnapshot,
    robot_mode: i32,
    safety_mode: i32,
    runtime_state: u32,
    refuse: bool,
}

/// The running server. Dropping it stops its thread.
#[derive(Debug)]
pub struct RtdeTestServer {
    addr: SocketAddr,
    input_register_base: usize,
    shared: Arc<Mutex<Shared>>,
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
}

fn lock(shared: &Mutex<Shared>) -> MutexGuard<'_, Shared> {
    // A panic in the server thread must not hide the test's own assertion.
    shared.lock().unwrap_or_else(|poisoned| poisoned.into_inner())
}

impl RtdeTestServer {
    /// Binds 127.0.0.1 on a free port and starts serving.
    pub fn start(config: TestServerConfig) -> std::io::Result<Self> {
        let listener = TcpListener::bind("127.0.0.1:0")?;
        listener.set_nonblocking(true)?;
        let addr = listener.local_addr()?;
        let shared = Arc::new(Mutex::new(Shared {
            snapshot: ServerSnapshot {
                connections: 0,
                started_sessions: 0,
                tcp_m: config.initial_tcp_m,
                inputs_received: 0,
                first_inputs: Vec::new(),
                last_input: None,
                data_packages_sent: 0,
                faults_injected: 0,
                requested_frequency_hz: None,
                client_errors: Vec::new(),
                moving: false,
            },
            robot_mode: ROBOT_MODE_RUNNING,
            safety_mode: SAFETY_MODE_NORMAL,
            runtime_state: RUNTIME_STATE_PLAYING,
            refuse: false,
        }));
        let stop = Arc::new(AtomicBool::new(false));
        let input_register_base = config.input_register_base;
        let thread = {
            let (shared, stop) = (Arc::clone(&shared), Arc::clone(&stop));
            std::thread::Builder::new()
                .name("rtde-test-server".into())
                .spawn(move || serve(listener, config, shared, stop))?
        };
        Ok(Self { addr, input_register_base, shared, stop, thread: Some(thread) })
    }

    /// The bound address (127.0.0.1 and a free port).
    pub fn addr(&self) -> SocketAddr {
        self.addr
    }

    /// A driver config pointing at this server, with short timeouts and a
    /// fast back-off suited to tests.
    pub fn rtde_config(&self) -> RtdeConfig {
        RtdeConfig {
            host: self.addr.ip().to_string(),
            port: self.addr.port(),
            output_frequency_hz: None,
            connect_timeout_s: 1.0,
            io_timeout_s: 0.5,
            reconnect: ReconnectPolicy { max_attempts: 3, initial_backoff_s: 0.05, max_backoff_s: 0.2 },
            input_register_base: self.input_register_base,
            max_tcp_speed_mps: 0.25,
            stalled_reads: 3,
        }
    }

    /// What the server has seen so far.
    pub fn snapshot(&self) -> ServerSnapshot {
        lock(&self.shared).snapshot.clone()
    }

    /// Sets the reported robot mode, safety mode and program state (e.g. a
    /// protective stop is safety_mode 3).
    pub fn set_modes(&self, robot_mode: i32, safety_mode: i32, runtime_state: u32) {
        let mut s = lock(&self.shared);
        s.robot_mode = robot_mode;
        s.safety_mode = safety_mode;
        s.runtime_state = runtime_state;
    }

    /// Puts the TCP at `tcp_m`, as a hand moving the arm in freedrive would.
    pub fn move_by_hand(&self, tcp_m: [f64; 3]) {
        lock(&self.shared).snapshot.tcp_m = tcp_m;
    }

    /// While set, new connections are accepted and closed at once, as a
    /// controller that is rebooting would.
    pub fn refuse_connections(&self, refuse: bool) {
        lock(&self.shared).refuse = refuse;
    }

    /// Polls `condition` on the snapshot every 2 ms until it holds or
    /// `timeout` passes; returns whether it held.
    pub fn wait_for(&self, timeout: Duration, condition: impl Fn(&ServerSnapshot) -> bool) -> bool {
        let deadline = Instant::now() + timeout;
        loop {
            if condition(&self.snapshot()) {
                return true;
            }
            if Instant::now() >= deadline {
                return false;
            }
            std::thread::sleep(Duration::from_millis(2));
        }
    }
}

impl Drop for RtdeTestServer {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::SeqCst);
        if let Some(t) = self.thread.take()
            && t.join().is_err()
        {
            tracing::error!("RTDE test server thread panicked");
        }
    }
}

fn serve(listener: TcpListener, config: TestServerConfig, shared: Arc<Mutex<Shared>>, stop: Arc<AtomicBool>) {
    let mut session_index = 0usize;
    while !stop.load(Ordering::SeqCst) {
        match listener.accept() {
            Ok((stream, _)) => {
                lock(&shared).snapshot.connections += 1;
                if lock(&shared).refuse {
                    drop(stream);
                    continue;
                }
                let plan = config.sessions.get(session_index).copied().unwrap_or_default();
                session_index += 1;
                let mut session = Session::new(stream, &config, plan, &shared, &stop);
                if let Err(e) = session.run() {
                    tracing::debug!(error = %e, "RTDE test session ended");
                }
                lock(&shared).snapshot.moving = false;
            }
            Err(e) if e.kind() == ErrorKind::WouldBlock => {
                std::thread::sleep(Duration::from_millis(1));
            }
            Err(e) => {
                tracing::warn!(error = %e, "RTDE test server accept failed");
                std::thread::sleep(Duration::from_millis(5));
            }
        }
    }
}

/// The type the guide's output table gives `name`, for the outputs the server knows.
fn output_type(name: &str) -> Option<&'static str> {
    Some(match name {
        "timestamp" | "speed_scaling" | "target_speed_fraction" => "DOUBLE",
        "actual_TCP_pose" | "actual_TCP_speed" | "actual_q" | "actual_qd" | "target_TCP_pose" => "VECTOR6D",
        "robot_mode" | "safety_mode" => "INT32",
        "runtime_state" | "robot_status_bits" | "safety_status_bits" => "UINT32",
        "actual_digital_input_bits" | "actual_digital_output_bits" => "UINT64",
        _ => return None,
    })
}

/// The type of an input register (`input_{double,int,bit}_register_N`, N < 48).
fn input_type(name: &str) -> Option<&'static str> {
    let register = |prefix: &str| {
        name.strip_prefix(prefix)
            .and_then(|n| n.parse::<u32>().ok())
            .is_some_and(|n| n < 48)
    };
    if register("input_double_register_") {
        Some("DOUBLE")
    } else if register("input_int_register_") {
        Some("INT32")
    } else if register("input_bit_register_") {
        Some("BOOL")
    } else {
        None
    }
}

/// A recipe the server has set up: its id and its variables with their types.
#[derive(Debug, Clone)]
struct Served {
    id: u8,
    fields: Vec<(String, &'static str)>,
}

struct Session<'a> {
    stream: TcpStream,
    buffer: Deframer,
    config: &'a TestServerConfig,
    plan: SessionPlan,
    shared: &'a Mutex<Shared>,
    stop: &'a AtomicBool,
    protocol_ok: bool,
    outputs: Option<(Served, f64)>,
    inputs: Option<Served>,
    started: bool,
    sent_this_session: u64,
    inputs_this_session: u64,
    registers: HashMap<String, Written>,
    last_heartbeat: i32,
    last_heartbeat_change: Instant,
    origin: Instant,
    /// The timestamp a `FrozenClock` fault keeps sending.
    frozen_at: Option<f64>,
    /// The timestamp of the last data package sent.
    last_stamp_s: f64,
    last_step: Instant,
    next_send: Instant,
}

type SessionResult = Result<(), String>;

impl<'a> Session<'a> {
    fn new(
        stream: TcpStream,
        config: &'a TestServerConfig,
        plan: SessionPlan,
        shared: &'a Mutex<Shared>,
        stop: &'a AtomicBool,
    ) -> Self {
        let now = Instant::now();
        Self {
            stream,
            buffer: Deframer::default(),
            config,
            plan,
            shared,
            stop,
            protocol_ok: false,
            outputs: None,
            inputs: None,
            started: false,
            sent_this_session: 0,
            inputs_this_session: 0,
            registers: HashMap::new(),
            last_heartbeat: 0,
            last_heartbeat_change: now,
            origin: now,
            frozen_at: None,
            last_stamp_s: 0.0,
            last_step: now,
            next_send: now,
        }
    }

    fn run(&mut self) -> SessionResult {
        let io = |e: std::io::Error| e.to_string();
        self.stream.set_nodelay(true).map_err(io)?;
        self.stream.set_read_timeout(Some(Duration::from_millis(1))).map_err(io)?;
        self.stream.set_write_timeout(Some(Duration::from_secs(1))).map_err(io)?;
        let mut chunk = [0u8; 4096];
        while !self.stop.load(Ordering::SeqCst) {
            match self.stream.read(&mut chunk) {
                Ok(0) => return Ok(()),
                Ok(n) => self.buffer.feed(&chunk[..n]),
                Err(e) if matches!(e.kind(), ErrorKind::WouldBlock | ErrorKind::TimedOut) => {}
                Err(e) if e.kind() == ErrorKind::Interrupted => {}
                Err(e) => return Err(e.to_string()),
            }
            loop {
                match self.buffer.pop() {
                    Ok(Some((package_type, payload))) => self.handle(package_type, &payload)?,
                    Ok(None) => break,
                    Err(e) => return self.client_error(e),
                }
            }
            self.step_program();
            if self.started && Instant::now() >= self.next_send {
                self.send_state()?;
            }
        }
        Ok(())
    }

    fn client_error(&self, what: String) -> SessionResult {
        lock(self.shared).snapshot.client_errors.push(what.clone());
        Err(what)
    }

    fn send(&mut self, package_type: u8, payload: &[u8]) -> SessionResult {
        let bytes = controller_wire::frame(package_type, payload)
            .ok_or_else(|| format!("a {}-byte payload does not fit a package", payload.len()))?;
        self.send_raw(&bytes)
    }

    fn send_raw(&mut self, bytes: &[u8]) -> SessionResult {
        self.stream.write_all(bytes).map_err(|e| e.to_string())
    }

    fn handle(&mut self, package_type: u8, payload: &[u8]) -> SessionResult {
        let fault = self.plan.handshake;
        match package_type {
            kind::REQUEST_PROTOCOL_VERSION => {
                let version = match controller_wire::parse_protocol_request(payload) {
                    Ok(v) => v,
                    Err(e) => return self.client_error(e),
                };
                let ok = version == controller_wire::PROTOCOL_VERSION
                    && fault != Some(HandshakeFault::RejectProtocolVersion);
                self.protocol_ok = ok;
                self.send(package_type, &controller_wire::accepted(ok))
            }
            kind::GET_URCONTROL_VERSION => {
                if !payload.is_empty() {
                    return self.client_error("controller version request has a payload".into());
                }
                let mut reply = controller_wire::version_reply(self.config.model.version());
                if fault == Some(HandshakeFault::TruncatedVersionReply) {
                    reply.pop();
                }
                self.send(package_type, &reply)
            }
            kind::SETUP_OUTPUTS => self.set_up_outputs(payload),
            kind::SETUP_INPUTS => self.set_up_inputs(payload),
            kind::START => {
                if !payload.is_empty() {
                    return self.client_error("start request has a payload".into());
                }
                let ok = self.outputs.is_some() && fault != Some(HandshakeFault::RejectStart);
                if ok && fault == Some(HandshakeFault::DataBeforeStartReply)
                    && let Some((served, _)) = self.outputs.clone()
                {
                    let (tcp, modes) = self.pose_and_modes();
                    self.send(kind::DATA_PACKAGE, &state_payload(&served, 0.0, tcp, modes))?;
                }
                if ok && !self.started {
                    self.started = true;
                    lock(self.shared).snapshot.started_sessions += 1;
                    self.next_send = Instant::now();
                }
                self.send(package_type, &controller_wire::accepted(ok))
            }
            kind::PAUSE => {
                if !payload.is_empty() {
                    return self.client_error("pause request has a payload".into());
                }
                self.started = false;
                self.send(package_type, &controller_wire::accepted(true))
            }
            kind::DATA_PACKAGE => self.receive_inputs(payload),
            other => self.client_error(format!("client sent package type {other}")),
        }
    }

    fn set_up_outputs(&mut self, payload: &[u8]) -> SessionResult {
        let fault = self.plan.handshake;
        if fault == Some(HandshakeFault::SilentOnSetup) {
            return Ok(());
        }
        if !self.protocol_ok {
            return self.client_error("output setup before protocol v2 was agreed".into());
        }
        let (frequency, names) = match controller_wire::parse_output_setup(payload) {
            Ok(v) => v,
            Err(e) => return self.client_error(e),
        };
        lock(self.shared).snapshot.requested_frequency_hz = Some(frequency);
        let max = self.config.model.max_frequency_hz();
        if !(frequency > 0.0 && frequency <= max) {
            let text = format!("Requested frequency {frequency} Hz is out of range");
            // Warning level 1: ERROR_MESSAGE.
            self.send(kind::TEXT_MESSAGE, &controller_wire::text_message(&text, "RTDE", 1))?;
            let not_found = vec!["NOT_FOUND"; names.len()];
            return self.send(kind::SETUP_OUTPUTS, &controller_wire::setup_reply(0, &not_found));
        }
        let labels: Vec<&'static str> = names
            .iter()
            .map(|name| {
                output_type(name)
                    .filter(|_| !(fault == Some(HandshakeFault::MissingOutput) && name == "actual_TCP_pose"))
                    .unwrap_or("NOT_FOUND")
            })
            .collect();
        let complete = !labels.contains(&"NOT_FOUND");
        let id = u8::from(complete);
        if complete {
            let fields = names.into_iter().zip(labels.iter().copied()).collect();
            self.outputs = Some((Served { id, fields }, frequency));
        }
        let reply_type =
            if fault == Some(HandshakeFault::WrongReplyType) { kind::SETUP_INPUTS } else { kind::SETUP_OUTPUTS };
        self.send(reply_type, &controller_wire::setup_reply(id, &labels))
    }

    fn set_up_inputs(&mut self, payload: &[u8]) -> SessionResult {
        let names = match controller_wire::parse_input_setup(payload) {
            Ok(v) => v,
            Err(e) => return self.client_error(e),
        };
        let in_use = self.plan.handshake == Some(HandshakeFault::InputsInUse);
        let labels: Vec<&'static str> = names
            .iter()
            .map(|name| match input_type(name) {
                Some(_) if in_use => "IN_USE",
                Some(label) => label,
                None => "NOT_FOUND",
            })
            .collect();
        let complete = labels.iter().all(|l| controller_wire::width_of(l).is_some());
        let id = u8::from(complete);
        if complete {
            self.inputs = Some(Served { id, fields: names.into_iter().zip(labels.iter().copied()).collect() });
        }
        self.send(kind::SETUP_INPUTS, &controller_wire::setup_reply(id, &labels))
    }

    fn receive_inputs(&mut self, payload: &[u8]) -> SessionResult {
        let Some(served) = self.inputs.clone() else {
            return self.client_error("input data before input setup".into());
        };
        let values = match controller_wire::parse_inputs(payload, served.id, &served.fields) {
            Ok(v) => v,
            Err(e) => return self.client_error(e),
        };
        self.registers.extend(values);
        let linear = [0, 1, 2].map(|i| self.double_register(i));
        let mode = self.int_register(0);
        if mode != self.last_heartbeat {
            self.last_heartbeat = mode;
            self.last_heartbeat_change = Instant::now();
        }
        self.inputs_this_session += 1;
        let mut s = lock(self.shared);
        s.snapshot.inputs_received += 1;
        s.snapshot.last_input = Some((linear, mode));
        if self.inputs_this_session == 1 {
            s.snapshot.first_inputs.push((linear, mode));
        }
        Ok(())
    }

    fn double_register(&self, i: usize) -> f64 {
        match self.registers.get(&format!("input_double_register_{}", self.config.input_register_base + i)) {
            Some(Written::Double(v)) => *v,
            _ => 0.0,
        }
    }

    fn int_register(&self, i: usize) -> i32 {
        match self.registers.get(&format!("input_int_register_{}", self.config.input_register_base + i)) {
            Some(Written::Int(v)) => *v,
            _ => 0,
        }
    }

    fn pose_and_modes(&self) -> ([f64; 3], (i32, i32, u32)) {
        let s = lock(self.shared);
        (s.snapshot.tcp_m, (s.robot_mode, s.safety_mode, s.runtime_state))
    }

    /// The URScript program: speedl with the register twist while the mode
    /// word is positive and keeps changing, stop otherwise.
    fn step_program(&mut self) {
        let now = Instant::now();
        let dt = (now - self.last_step).as_secs_f64();
        self.last_step = now;
        let fresh = self.last_heartbeat > 0
            && (now - self.last_heartbeat_change).as_secs_f64() < self.config.heartbeat_timeout_s;
        let v = [0, 1, 2].map(|i| self.double_register(i));
        let mut s = lock(self.shared);
        let ready = s.robot_mode == ROBOT_MODE_RUNNING
            && s.safety_mode == SAFETY_MODE_NORMAL
            && s.runtime_state == RUNTIME_STATE_PLAYING;
        let moving = fresh && ready && v.iter().all(|x| x.is_finite());
        s.snapshot.moving = moving;
        if moving {
            for (p, vi) in s.snapshot.tcp_m.iter_mut().zip(v) {
                *p += vi * dt;
            }
        }
    }

    fn send_state(&mut self) -> SessionResult {
        let Some((served, frequency)) = self.outputs.clone() else {
            return Ok(());
        };
        self.next_send += Duration::from_secs_f64(1.0 / frequency);
        if let Some((fault, after)) = self.plan.stream
            && self.sent_this_session >= after
        {
            return self.inject(fault, &served);
        }
        let (tcp, modes) = self.pose_and_modes();
        let stamp = self.origin.elapsed().as_secs_f64();
        self.send_data(&state_payload(&served, stamp, tcp, modes), stamp)
    }

    /// Sends one output data package stamped `stamp_s` and counts it.
    fn send_data(&mut self, payload: &[u8], stamp_s: f64) -> SessionResult {
        self.send(kind::DATA_PACKAGE, payload)?;
        self.last_stamp_s = stamp_s;
        self.sent_this_session += 1;
        lock(self.shared).snapshot.data_packages_sent += 1;
        Ok(())
    }

    fn inject(&mut self, fault: StreamFault, served: &Served) -> SessionResult {
        lock(self.shared).snapshot.faults_injected += 1;
        let (tcp, modes) = self.pose_and_modes();
        let now = self.origin.elapsed().as_secs_f64();
        let good = state_payload(served, now, tcp, modes);
        match fault {
            StreamFault::Disconnect => Err("disconnect injected".into()),
            StreamFault::Truncate => {
                let mut bytes = controller_wire::frame(kind::DATA_PACKAGE, &good).ok_or("package too long")?;
                let announced = (bytes.len() + 40) as u16;
                bytes[..2].copy_from_slice(&announced.to_be_bytes());
                self.send_raw(&bytes)?;
                Err("truncated package injected".into())
            }
            StreamFault::BadSize => {
                self.send_raw(&[0, 2, kind::DATA_PACKAGE, 0, 0, 0])?;
                self.hold_open()
            }
            StreamFault::WrongRecipe => {
                let mut bad = good;
                bad[0] = served.id.wrapping_add(7);
                self.send(kind::DATA_PACKAGE, &bad)?;
                self.hold_open()
            }
            StreamFault::ShortData => {
                self.send(kind::DATA_PACKAGE, &good[..good.len() - 5])?;
                self.hold_open()
            }
            StreamFault::UnknownType => {
                self.send(b'Z', &[1, 2, 3])?;
                self.hold_open()
            }
            StreamFault::NanPose => {
                self.send(kind::DATA_PACKAGE, &state_payload(served, now, [f64::NAN, tcp[1], tcp[2]], modes))?;
                self.sent_this_session += 1;
                self.hold_open()
            }
            StreamFault::Garbage => {
                // A deterministic byte pattern that is not a valid stream.
                let garbage: Vec<u8> = (0..64u32).map(|i| (i * 37 + 11) as u8).collect();
                self.send_raw(&garbage)?;
                self.hold_open()
            }
            StreamFault::Stall => self.hold_open(),
            StreamFault::FrozenClock => {
                let frozen = *self.frozen_at.get_or_insert(now);
                self.send_data(&state_payload(served, frozen, tcp, modes), frozen)
            }
            StreamFault::PoseJump => {
                self.send_data(&state_payload(served, now, [tcp[0] + 0.1, tcp[1], tcp[2]], modes), now)
            }
            StreamFault::OutOfOrder => {
                let earlier = self.last_stamp_s - 0.01;
                self.send(kind::DATA_PACKAGE, &state_payload(served, earlier, tcp, modes))?;
                self.sent_this_session += 1;
                self.hold_open()
            }
            StreamFault::UnpromptedReply => {
                self.send(kind::START, &controller_wire::accepted(true))?;
                self.hold_open()
            }
            StreamFault::Flood => {
                // Bursts of 256 valid packages, each burst stamped with the time it is
                // made (a controller whose clock runs, sending far too much).
                while !self.stop.load(Ordering::SeqCst) {
                    let payload = state_payload(served, self.origin.elapsed().as_secs_f64(), tcp, modes);
                    let bytes = controller_wire::frame(kind::DATA_PACKAGE, &payload).ok_or("package too long")?;
                    let burst: Vec<u8> = std::iter::repeat_n(bytes.iter().copied(), 256).flatten().collect();
                    self.send_raw(&burst)?;
                }
                Ok(())
            }
        }
    }

    /// Keeps the socket open, reading and discarding, without sending, until
    /// the client leaves or the server stops.
    fn hold_open(&mut self) -> SessionResult {
        let mut chunk = [0u8; 4096];
        while !self.stop.load(Ordering::SeqCst) {
            match self.stream.read(&mut chunk) {
                Ok(0) => return Ok(()),
                Ok(_) => {}
                Err(e) if matches!(e.kind(), ErrorKind::WouldBlock | ErrorKind::TimedOut) => {}
                Err(e) if e.kind() == ErrorKind::Interrupted => {}
                Err(_) => return Ok(()),
            }
        }
        Ok(())
    }
}

/// An output data package for the recipe: `uint8 recipe id`, then each output in
/// recipe order, big-endian; outputs the program does not model read as zeros.
fn state_payload(served: &Served, timestamp_s: f64, tcp: [f64; 3], (robot_mode, safety_mode, runtime_state): (i32, i32, u32)) -> Vec<u8> {
    let mut out = vec![served.id];
    for (name, label) in &served.fields {
        match name.as_str() {
            "timestamp" => controller_wire::put_double(&mut out, timestamp_s),
            "actual_TCP_pose" => {
                for v in [tcp[0], tcp[1], tcp[2], 0.0, std::f64::consts::PI, 0.0] {
                    controller_wire::put_double(&mut out, v);
                }
            }
            "robot_mode" => controller_wire::put_word(&mut out, robot_mode as u32),
            "safety_mode" => controller_wire::put_word(&mut out, safety_mode as u32),
            "runtime_state" => controller_wire::put_word(&mut out, runtime_state),
            _ => out.resize(out.len() + controller_wire::width_of(label).unwrap_or(0), 0),
        }
    }
    out
}
