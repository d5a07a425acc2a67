//! A fake UR controller's text ports, for tests: the Dashboard Server (one reply line per
//! command line, with the replies and state changes of UR's Dashboard Server manual) and
//! the secondary interface (a URScript program in, which then "plays"). It is written from
//! the manual, apart from the client in [`crate::rtde::dashboard`], so that a mistake in
//! one is not mirrored in the other.
//!
//! Power-on and brake release take a few `robotmode` polls to complete, as on a real
//! controller, so that a client that does not wait for them is caught.

use std::io::{BufRead, BufReader, Read, Write};
use std::net::{TcpListener, TcpStream};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;

/// What the fake controller is, and what it has seen.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct FakeState {
    pub robot_mode: &'static str,
    pub safety_status: &'static str,
    /// `Some(name)` while a program plays.
    pub playing: Option<String>,
    pub remote_control: bool,
    pub popup_closed: bool,
    /// Every dashboard command line received, in order.
    pub commands: Vec<String>,
    /// Every program received on the secondary interface.
    pub programs: Vec<String>,
    /// `robotmode` polls left before a transition in progress completes.
    pub pending: Option<(u32, &'static str)>,
}

impl Default for FakeState {
    fn default() -> Self {
        Self {
            robot_mode: "POWER_OFF",
            safety_status: "NORMAL",
            playing: None,
            remote_control: true,
            popup_closed: false,
            commands: Vec::new(),
            programs: Vec::new(),
            pending: None,
        }
    }
}

/// The reply to one command, and the state change it makes.
fn reply(state: &mut FakeState, command: &str) -> String {
    state.commands.push(command.to_owned());
    let local = |what: &str| format!("Command is not allowed due to the robot being in local control: {what}");
    match command {
        "robotmode" => {
            if let Some((polls, to)) = state.pending {
                if polls == 0 {
                    state.robot_mode = to;
                    state.pending = None;
                } else {
                    state.pending = Some((polls - 1, to));
                }
            }
            format!("Robotmode: {}", state.robot_mode)
        }
        "safetystatus" => format!("Safetystatus: {}", state.safety_status),
        "programState" => match &state.playing {
            Some(name) => format!("PLAYING {name}"),
            None => "STOPPED <unnamed>".into(),
        },
        "is in remote control" => state.remote_control.to_string(),
        "PolyscopeVersion" => "URSoftware 5.11.1.108318 (Nov 17 2021)".into(),
        "power on" if !state.remote_control => local("power on"),
        "power on" => {
            if state.robot_mode == "POWER_OFF" {
                state.robot_mode = "POWER_ON";
                state.pending = Some((2, "IDLE"));
            }
            "Powering on".into()
        }
        "brake release" if !state.remote_control => local("brake release"),
        "brake release" => {
            if state.robot_mode == "IDLE" {
                state.robot_mode = "BACKDRIVE";
                state.pending = Some((1, "RUNNING"));
            }
            "Brake releasing".into()
        }
        "close safety popup" => {
            state.popup_closed = true;
            "closing safety popup".into()
        }
        "unlock protective stop" => {
            if state.safety_status == "PROTECTIVE_STOP" && state.popup_closed {
                state.safety_status = "NORMAL";
                "Protective stop releasing".into()
            } else if state.safety_status == "PROTECTIVE_STOP" {
                "Cannot unlock protective stop until the safety popup is closed".into()
            } else {
                "Protective stop releasing".into()
            }
        }
        "stop" => {
            state.playing = None;
            "Stopped".into()
        }
        "play" if state.robot_mode != "RUNNING" => "Failed to execute: play".into(),
        "play" => {
            state.playing = Some("<loaded>".into());
            "Starting program".into()
        }
        other if other.starts_with("load ") => format!("File not found: {}", &other[5..]),
        other => format!("could not understand: '{other}'"),
    }
}

fn serve_dashboard(stream: TcpStream, state: &Mutex<FakeState>) -> std::io::Result<()> {
    let mut writer = stream.try_clone()?;
    writer.write_all(b"Connected: Universal Robots Dashboard Server\n")?;
    for line in BufReader::new(stream).lines() {
        let line = line?;
        let command = line.trim();
        if command == "quit" {
            writer.write_all(b"Disconnected\n")?;
            return Ok(());
        }
        let answer = reply(&mut state.lock().unwrap_or_else(|p| p.into_inner()), command);
        writer.write_all(format!("{answer}\n").as_bytes())?;
    }
    Ok(())
}

/// A program plays when it is a whole `def name(): … end`, in a robot that is running.
fn serve_secondary(mut stream: TcpStream, state: &Mutex<FakeState>) -> std::io::Result<()> {
    let mut text = String::new();
    stream.read_to_string(&mut text)?;
    let mut state = state.lock().unwrap_or_else(|p| p.into_inner());
    let name = text.trim_start().strip_prefix("def ").and_then(|rest| rest.split('(').next()).map(str::to_owned);
    if let (Some(name), true, "RUNNING") = (name, text.trim_end().ends_with("end"), state.robot_mode) {
        state.playing = Some(name);
    }
    state.programs.push(text);
    Ok(())
}

/// The fake controller's two listening ports, on loopback.
#[derive(Debug)]
pub struct FakeController {
    pub dashboard_port: u16,
    pub secondary_port: u16,
    state: Arc<Mutex<FakeState>>,
    _threads: Vec<JoinHandle<()>>,
}

impl FakeController {
    /// Starts a controller in `state` on two free loopback ports.
    pub fn start(state: FakeState) -> std::io::Result<Self> {
        let state = Arc::new(Mutex::new(state));
        let dashboard = TcpListener::bind("127.0.0.1:0")?;
        let secondary = TcpListener::bind("127.0.0.1:0")?;
        let (dashboard_port, secondary_port) = (dashboard.local_addr()?.port(), secondary.local_addr()?.port());
        let mut threads = Vec::new();
        for (listener, is_dashboard) in [(dashboard, true), (secondary, false)] {
            let state = state.clone();
            threads.push(std::thread::spawn(move || {
                for stream in listener.incoming().map_while(Result::ok) {
                    let state = state.clone();
                    std::thread::spawn(move || {
                        let _ = if is_dashboard { serve_dashboard(stream, &state) } else { serve_secondary(stream, &state) };
                    });
                }
            }));
        }
        Ok(Self { dashboard_port, secondary_port, state, _threads: threads })
    }

    /// What the controller is now, and what it has seen.
    pub fn state(&self) -> FakeState {
        self.state.lock().unwrap_or_else(|p| p.into_inner()).clone()
    }
}
