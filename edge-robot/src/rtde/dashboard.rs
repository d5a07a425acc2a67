//! Bringing a UR controller up from software, with nothing typed on the pendant: the
//! Dashboard Server (TCP 29999: a text line per command, a text line per reply) for power,
//! brakes, protective stops and the safety state, and the secondary interface (TCP 30002)
//! for sending the URScript program that follows the RTDE registers.
//!
//! On e-Series controllers both need the robot in remote control (pendant: Settings →
//! System → Remote Control, then the remote/local switch at the top right).

use std::io::{BufRead, BufReader, Write};
use std::net::{SocketAddr, TcpStream, ToSocketAddrs};
use std::time::{Duration, Instant};

use crate::error::RobotError;

/// The Dashboard Server's port.
pub const DASHBOARD_PORT: u16 = 29999;
/// The secondary client interface's port (URScript in, robot state out).
pub const SECONDARY_PORT: u16 = 30002;

fn io(context: &'static str) -> impl Fn(std::io::Error) -> RobotError {
    move |e| RobotError::io(context, e)
}

/// A Dashboard Server session.
#[derive(Debug)]
pub struct Dashboard {
    reader: BufReader<TcpStream>,
    writer: TcpStream,
    /// The greeting the server sent on connecting.
    pub greeting: String,
}

/// The controller's state as the Dashboard Server reports it.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize)]
pub struct DashboardStatus {
    /// `robotmode`: NO_CONTROLLER, DISCONNECTED, CONFIRM_SAFETY, BOOTING, POWER_OFF,
    /// POWER_ON, IDLE, BACKDRIVE, RUNNING.
    pub robot_mode: String,
    /// `safetystatus`: NORMAL, REDUCED, PROTECTIVE_STOP, RECOVERY, SAFEGUARD_STOP,
    /// SYSTEM_EMERGENCY_STOP, ROBOT_EMERGENCY_STOP, VIOLATION, FAULT, …
    pub safety_status: String,
    /// `programState`: PLAYING, PAUSED or STOPPED, and the program's name.
    pub program_state: String,
    /// `is in remote control` (e-Series; `None` where the controller does not know the
    /// command, as CB3 does not).
    pub remote_control: Option<bool>,
    /// `PolyscopeVersion`.
    pub version: String,
}

impl DashboardStatus {
    /// Whether the arm can follow a program: powered, brakes released, no stop active.
    pub fn ready(&self) -> bool {
        self.robot_mode == "RUNNING" && self.safety_status == "NORMAL"
    }
}

/// The value after `Label: ` in a reply (`Robotmode: RUNNING` → `RUNNING`).
fn value_of(reply: &str) -> String {
    reply.split_once(':').map_or(reply, |(_, v)| v).trim().to_owned()
}

impl Dashboard {
    /// Connects and reads the greeting.
    pub fn connect(addr: SocketAddr, timeout: Duration) -> Result<Self, RobotError> {
        let stream = TcpStream::connect_timeout(&addr, timeout).map_err(io("connecting to the Dashboard Server"))?;
        stream.set_read_timeout(Some(timeout)).map_err(io("setting the dashboard timeout"))?;
        stream.set_write_timeout(Some(timeout)).map_err(io("setting the dashboard timeout"))?;
        let writer = stream.try_clone().map_err(io("cloning the dashboard socket"))?;
        let mut dashboard = Self { reader: BufReader::new(stream), writer, greeting: String::new() };
        dashboard.greeting = dashboard.read_line()?;
        if !dashboard.greeting.contains("Dashboard Server") {
            return Err(RobotError::Protocol(format!("not a UR Dashboard Server: it greeted {:?}", dashboard.greeting)));
        }
        Ok(dashboard)
    }

    fn read_line(&mut self) -> Result<String, RobotError> {
        let mut line = String::new();
        let n = self.reader.read_line(&mut line).map_err(io("reading a dashboard reply"))?;
        if n == 0 {
            return Err(RobotError::ConnectionClosed("reading a dashboard reply"));
        }
        Ok(line.trim_end().to_owned())
    }

    /// Sends one command and returns its reply line.
    pub fn command(&mut self, command: &str) -> Result<String, RobotError> {
        if command.contains('\n') {
            return Err(RobotError::Protocol(format!("a dashboard command is one line: {command:?}")));
        }
        self.writer.write_all(format!("{command}\n").as_bytes()).map_err(io("sending a dashboard command"))?;
        self.read_line()
    }

    /// Sends a command whose reply must start with `expected` (case-insensitive);
    /// anything else is the controller's refusal, returned as the error.
    fn expect(&mut self, command: &str, expected: &str) -> Result<String, RobotError> {
        let reply = self.command(command)?;
        if reply.to_ascii_lowercase().starts_with(&expected.to_ascii_lowercase()) {
            Ok(reply)
        } else {
            Err(RobotError::Protocol(format!("{command:?}: the controller replied {reply:?}")))
        }
    }

    pub fn robot_mode(&mut self) -> Result<String, RobotError> {
        Ok(value_of(&self.expect("robotmode", "Robotmode:")?))
    }

    pub fn safety_status(&mut self) -> Result<String, RobotError> {
        Ok(value_of(&self.expect("safetystatus", "Safetystatus:")?))
    }

    /// Everything `shapeservo robot status` prints.
    pub fn status(&mut self) -> Result<DashboardStatus, RobotError> {
        let robot_mode = self.robot_mode()?;
        let safety_status = self.safety_status()?;
        let program_state = self.command("programState")?;
        let remote = self.command("is in remote control")?;
        let remote_control = match remote.trim() {
            "true" => Some(true),
            "false" => Some(false),
            _ => None,
        };
        let version = value_of(&self.command("PolyscopeVersion")?);
        Ok(DashboardStatus { robot_mode, safety_status, program_state, remote_control, version })
    }

    /// Asks `command` (expecting `reply`), then polls `robotmode` until it reads `mode`.
    fn command_until_mode(&mut self, command: &str, reply: &str, mode: &str, timeout: Duration, poll: Duration) -> Result<(), RobotError> {
        self.expect(command, reply)?;
        let deadline = Instant::now() + timeout;
        loop {
            let now = self.robot_mode()?;
            if now == mode {
                return Ok(());
            }
            if Instant::now() >= deadline {
                return Err(RobotError::Protocol(format!("after {command:?} the robot is in mode {now}, not {mode}, after {timeout:?}")));
            }
            std::thread::sleep(poll);
        }
    }

    pub fn power_on(&mut self, timeout: Duration, poll: Duration) -> Result<(), RobotError> {
        self.command_until_mode("power on", "Powering on", "IDLE", timeout, poll)
    }

    pub fn brake_release(&mut self, timeout: Duration, poll: Duration) -> Result<(), RobotError> {
        self.command_until_mode("brake release", "Brake releasing", "RUNNING", timeout, poll)
    }

    pub fn unlock_protective_stop(&mut self) -> Result<String, RobotError> {
        self.expect("unlock protective stop", "Protective stop releasing")
    }

    pub fn close_safety_popup(&mut self) -> Result<String, RobotError> {
        self.expect("close safety popup", "closing safety popup")
    }

    /// Loads a program saved on the controller (`.urp`).
    pub fn load(&mut self, program: &str) -> Result<String, RobotError> {
        self.expect(&format!("load {program}"), "Loading program")
    }

    pub fn play(&mut self) -> Result<String, RobotError> {
        self.expect("play", "Starting program")
    }

    pub fn stop(&mut self) -> Result<String, RobotError> {
        self.expect("stop", "Stopped")
    }
}

/// The part of a script file the secondary interface takes: from its first `def` line to
/// the last `end` at the start of a line. The comments before it and a call after it (a
/// file run from the pendant calls its function; the interface runs a `def` by itself)
/// are left out.
pub fn secondary_text(program: &str) -> Result<String, RobotError> {
    let lines: Vec<&str> = program.lines().collect();
    let start = lines.iter().position(|l| l.starts_with("def "));
    let end = lines.iter().rposition(|l| l.trim_end() == "end");
    match (start, end) {
        (Some(start), Some(end)) if start < end => Ok(lines[start..=end].join("\n") + "\n"),
        _ => Err(RobotError::Protocol("a URScript program is a `def name():` block closed by `end`".into())),
    }
}

/// Sends a URScript program over the secondary interface (its [`secondary_text`]); the
/// controller compiles and runs it at once, replacing the program that runs.
pub fn send_program(addr: SocketAddr, program: &str, timeout: Duration) -> Result<(), RobotError> {
    let text = secondary_text(program)?;
    let mut stream = TcpStream::connect_timeout(&addr, timeout).map_err(io("connecting to the secondary interface"))?;
    stream.set_write_timeout(Some(timeout)).map_err(io("setting the secondary timeout"))?;
    stream.write_all(text.as_bytes()).map_err(io("sending the program"))?;
    stream.flush().map_err(io("sending the program"))
}

/// A program that holds the arm in freedrive for `seconds`, so that it can be moved by
/// hand (teaching a workspace, a target shape); it ends by itself.
pub fn freedrive_program(seconds: f64) -> Result<String, RobotError> {
    if !seconds.is_finite() || seconds <= 0.0 || seconds > 600.0 {
        return Err(RobotError::Protocol(format!("freedrive lasts between 0 and 600 s, not {seconds}")));
    }
    Ok(format!(
        "def shapeservo_freedrive():\n  freedrive_mode()\n  t = 0.0\n  while t < {seconds:.3}:\n    sync()\n    t = t + get_steptime()\n  end\n  end_freedrive_mode()\nend\n"
    ))
}

/// The controller's text ports (UR's are fixed; tests and port forwards use others).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct UrPorts {
    pub dashboard: u16,
    pub secondary: u16,
}

impl Default for UrPorts {
    fn default() -> Self {
        Self { dashboard: DASHBOARD_PORT, secondary: SECONDARY_PORT }
    }
}

/// The address of `port` on `host`.
pub fn resolve(host: &str, port: u16) -> Result<SocketAddr, RobotError> {
    (host, port)
        .to_socket_addrs()
        .map_err(io("resolving the controller"))?
        .next()
        .ok_or_else(|| RobotError::Protocol(format!("{host} resolves to no address")))
}

/// What `bringup` did, step by step.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize)]
pub struct Bringup {
    pub steps: Vec<String>,
    pub status: DashboardStatus,
}

/// Powers the arm on, releases its brakes and starts `program` (URScript, sent over the
/// secondary interface), checking the controller's state at each step. A protective stop
/// is unlocked only when `unlock_protective_stop` is set: it follows a collision or a limit
/// the arm hit, which someone should look at first.
pub fn bringup(
    host: &str,
    ports: UrPorts,
    program: &str,
    unlock_protective_stop: bool,
    timeout: Duration,
    poll: Duration,
) -> Result<Bringup, RobotError> {
    let mut dashboard = Dashboard::connect(resolve(host, ports.dashboard)?, timeout)?;
    let mut steps = vec![format!("connected: {}", dashboard.greeting)];
    let before = dashboard.status()?;
    if before.remote_control == Some(false) {
        return Err(RobotError::Protocol(
            "the robot is in local control: switch it to remote control on the pendant".into(),
        ));
    }
    match before.safety_status.as_str() {
        "NORMAL" | "REDUCED" => {}
        "PROTECTIVE_STOP" if unlock_protective_stop => {
            steps.push(dashboard.close_safety_popup()?);
            steps.push(dashboard.unlock_protective_stop()?);
        }
        other => {
            return Err(RobotError::Protocol(format!(
                "safety status {other}: clear it on the pendant first{}",
                if other == "PROTECTIVE_STOP" { " (or pass --unlock-protective-stop)" } else { "" }
            )));
        }
    }
    if before.robot_mode != "RUNNING" {
        if before.robot_mode != "IDLE" {
            dashboard.power_on(timeout, poll)?;
            steps.push("powered on".into());
        }
        dashboard.brake_release(timeout, poll)?;
        steps.push("brakes released".into());
    }
    // A program still playing is stopped first, so that "playing" below is the new one.
    if dashboard.command("programState")?.starts_with("PLAYING") {
        steps.push(format!("stopped the running program: {}", dashboard.stop()?));
    }
    send_program(resolve(host, ports.secondary)?, program, timeout)?;
    steps.push(format!("program sent ({} lines)", program.lines().count()));
    let deadline = Instant::now() + timeout;
    let status = loop {
        let status = dashboard.status()?;
        if status.program_state.starts_with("PLAYING") {
            break status;
        }
        if Instant::now() >= deadline {
            return Err(RobotError::Protocol(format!("the program is not running: {}", status.program_state)));
        }
        std::thread::sleep(poll);
    };
    steps.push(format!("running: {}", status.program_state));
    Ok(Bringup { steps, status })
}
