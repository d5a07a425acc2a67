//! `shapeservo doctor`: checks a running cell from any machine and prints a pass/fail table
//! with figures: the live nodes and the protocol version of what they send, the clock
//! offset to each sender, the rate on every key, whether the router refuses a put this
//! login may not make, the robot's mode and safety state, and the camera's stream.
//!
//! Everything is read off the cell's own traffic for a window (3 s by default); the only
//! thing the doctor sends is the access-control probe: a payload that is no message, on
//! the planner's status key, which only the planner may put and which nothing acts on.

use std::collections::BTreeMap;
use std::time::{Duration, Instant};

use shapeservo_protocol::clock::SenderClock;
use shapeservo_protocol::{CellId, MessageKind, Observation, PROTOCOL_VERSION, RobotMode, RobotState, decode, keys, peek_kind};

use crate::hz::RateWindow;

/// A check's verdict.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
pub enum Verdict {
    Pass,
    Warn,
    Fail,
}

/// One row of the table.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Check {
    pub check: String,
    pub verdict: Verdict,
    pub figure: String,
}

/// The whole report.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Report {
    pub cell: String,
    pub window_s: f64,
    pub checks: Vec<Check>,
}

impl Report {
    /// Whether any check failed.
    pub fn failed(&self) -> bool {
        self.checks.iter().any(|c| c.verdict == Verdict::Fail)
    }

    /// The table, for people.
    pub fn table(&self) -> String {
        let width = self.checks.iter().map(|c| c.check.len()).max().unwrap_or(5).max(5);
        let mut out = format!("shapeservo doctor: cell {}, {:.1} s of traffic\n", self.cell, self.window_s);
        for c in &self.checks {
            let verdict = match c.verdict {
                Verdict::Pass => "pass",
                Verdict::Warn => "WARN",
                Verdict::Fail => "FAIL",
            };
            out.push_str(&format!("{verdict}  {:width$}  {}\n", c.check, c.figure));
        }
        out
    }
}

/// What the doctor expects of a healthy cell.
#[derive(Debug, Clone, PartialEq)]
pub struct Expectations {
    /// How long to listen.
    pub window: Duration,
    /// The least rate on the observation, robot state and command keys (Hz).
    pub min_rate_hz: f64,
    /// The largest clock offset (plus shortest transit) to a sender before a warning.
    pub max_offset: Duration,
    /// The roles whose liveliness must be present.
    pub roles: Vec<&'static str>,
    /// A periodic key silent this long at the end of the window has stalled.
    pub stall_after: Duration,
}

impl Default for Expectations {
    fn default() -> Self {
        Self {
            window: Duration::from_secs(3),
            min_rate_hz: 5.0,
            max_offset: Duration::from_millis(100),
            roles: vec!["camera", "robot", "planner"],
            stall_after: Duration::from_secs(1),
        }
    }
}

#[derive(Default)]
struct Seen {
    rates: BTreeMap<String, RateWindow>,
    kinds: BTreeMap<String, Option<MessageKind>>,
    versions: BTreeMap<String, u16>,
    clocks: BTreeMap<String, SenderClock>,
    robot: Option<RobotState>,
    observations: Vec<Observation>,
    probe_seen: bool,
}

const PROBE: &[u8] = b"shapeservo doctor: access-control probe (not a message)";

fn check(check: impl Into<String>, verdict: Verdict, figure: impl Into<String>) -> Check {
    Check { check: check.into(), verdict, figure: figure.into() }
}

/// Listens to `cell` on `session` for the expectations' window and judges what it saw.
/// `probe` is a second session with the same login, from which the access-control probe is
/// put (`None` leaves that check out).
pub async fn examine(
    session: &zenoh::Session,
    probe: Option<&zenoh::Session>,
    cell: &CellId,
    expect: &Expectations,
) -> anyhow::Result<Report> {
    let (_subscribers, mut rx) =
        shapeservo_protocol::session::subscribe_all(session, &crate::record::record_keys(Some(cell))?).await?;
    let alive = session
        .liveliness()
        .get(keys::alive_all(cell)?)
        .await
        .map_err(|e| anyhow::anyhow!("cannot ask for the live nodes: {e}"))?;
    let status_key = keys::planner_status(cell)?;
    // The probe goes out once the doctor's subscription has reached the probe's session
    // (a publisher there matches it), so that "not delivered" means refused, not early.
    let mut probe_sent = false;
    if let Some(probe) = probe {
        let publisher = probe
            .declare_publisher(status_key.clone())
            .await
            .map_err(|e| anyhow::anyhow!("cannot declare the probe: {e}"))?;
        let listener = publisher.matching_listener().await.map_err(|e| anyhow::anyhow!("matching listener: {e}"))?;
        let matched = publisher.matching_status().await.map_err(|e| anyhow::anyhow!("matching status: {e}"))?.matching()
            || tokio::time::timeout(expect.window, async {
                while let Ok(status) = listener.recv_async().await {
                    if status.matching() {
                        return true;
                    }
                }
                false
            })
            .await
            .unwrap_or(false);
        if matched {
            publisher.put(PROBE).await.map_err(|e| anyhow::anyhow!("cannot put the probe: {e}"))?;
            probe_sent = true;
        }
    }
    let started = Instant::now();
    let deadline = tokio::time::Instant::now() + expect.window;
    let mut seen = Seen::default();
    loop {
        let got = tokio::select! {
            got = rx.recv() => got,
            _ = tokio::time::sleep_until(deadline) => None,
        };
        let Some((key, bytes, received_ns)) = got else { break };
        if bytes == PROBE {
            seen.probe_seen = true;
            continue;
        }
        let kind = peek_kind(&bytes).ok();
        let decoded = shapeservo_protocol::decode_to_json(&bytes).ok();
        let seq = decoded.as_ref().and_then(|(_, v)| v["header"]["seq"].as_u64());
        seen.rates.entry(key.clone()).or_insert_with(|| RateWindow::new(1000)).record(started.elapsed(), seq);
        seen.kinds.insert(key.clone(), kind);
        if let Some((_, v)) = &decoded {
            let sender = v["header"]["sender"].as_str().unwrap_or("?").to_owned();
            if let Some(version) = v["header"]["version"].as_u64() {
                seen.versions.insert(sender.clone(), version as u16);
            }
            if let Some(stamp) = v["header"]["stamp_ns"].as_u64() {
                seen.clocks.entry(sender).or_default().observe(stamp, received_ns);
            }
        }
        match kind {
            Some(MessageKind::RobotState) => seen.robot = decode(&bytes).ok(),
            Some(MessageKind::Observation) => {
                if let Ok(obs) = decode::<Observation>(&bytes) {
                    seen.observations.push(obs);
                }
            }
            _ => {}
        }
    }
    let mut nodes: BTreeMap<String, Vec<String>> = BTreeMap::new();
    // The tokens' replies have long arrived by the end of the window.
    while let Ok(Some(reply)) = alive.try_recv() {
        if let Ok(sample) = reply.result() {
            // shapeservo/<cell>/alive/<role>/<node>
            let parts: Vec<&str> = sample.key_expr().as_str().split('/').collect();
            if let [.., role, node] = parts.as_slice() {
                nodes.entry((*role).to_owned()).or_default().push((*node).to_owned());
            }
        }
    }
    let probe = probe.map(|_| probe_sent);
    Ok(judge(cell, expect, &seen, &nodes, probe, started.elapsed()))
}

fn judge(
    cell: &CellId,
    expect: &Expectations,
    seen: &Seen,
    nodes: &BTreeMap<String, Vec<String>>,
    probe: Option<bool>,
    elapsed: Duration,
) -> Report {
    let mut checks = Vec::new();
    for role in &expect.roles {
        match nodes.get(*role) {
            Some(names) => checks.push(check(format!("node {role}"), Verdict::Pass, format!("live: {}", names.join(", ")))),
            None => checks.push(check(format!("node {role}"), Verdict::Fail, "no liveliness token")),
        }
    }
    for (role, names) in nodes.iter().filter(|(r, _)| !expect.roles.contains(&r.as_str())) {
        checks.push(check(format!("node {role}"), Verdict::Pass, format!("live: {}", names.join(", "))));
    }
    for (sender, version) in &seen.versions {
        let verdict = if *version == PROTOCOL_VERSION { Verdict::Pass } else { Verdict::Fail };
        checks.push(check(format!("protocol of {sender}"), verdict, format!("version {version} (this build: {PROTOCOL_VERSION})")));
    }
    for (sender, clock) in &seen.clocks {
        let offset_ms = clock.offset_ns().unwrap_or(0) as f64 / 1e6;
        let verdict = if offset_ms.abs() <= expect.max_offset.as_secs_f64() * 1e3 { Verdict::Pass } else { Verdict::Warn };
        checks.push(check(
            format!("clock of {sender}"),
            verdict,
            format!("this machine minus the sender, plus the shortest transit: {offset_ms:+.1} ms"),
        ));
    }
    let needed = [
        (keys::observations(cell).ok(), "observations"),
        (keys::robot_states(cell).ok(), "robot state"),
        (keys::command(cell).ok(), "commands"),
    ];
    for (pattern, what) in needed {
        let Some(pattern) = pattern else { continue };
        let matching: Vec<(&String, &RateWindow)> =
            seen.rates.iter().filter(|(k, _)| zenoh::key_expr::keyexpr::new(k.as_str()).is_ok_and(|k| pattern.intersects(k))).collect();
        if matching.is_empty() {
            checks.push(check(format!("rate of {what}"), Verdict::Fail, format!("nothing on {pattern}")));
        }
    }
    for (key, window) in &seen.rates {
        let kind = seen.kinds.get(key).copied().flatten().map_or("undecodable".to_owned(), |k| k.name().to_owned());
        let mut figure = match window.report() {
            Some(r) => format!("{:.2} Hz ({kind}), {} missed sequence numbers", r.rate_hz, r.missed_seq),
            None => format!("one message ({kind})"),
        };
        let rate = window.report().map_or(0.0, |r| r.rate_hz);
        let periodic = matches!(kind.as_str(), "Observation" | "RobotState" | "VelocityCommand");
        // A key that stopped part-way through the window still shows its earlier rate.
        let silent = elapsed.saturating_sub(window.last_arrival().unwrap_or_default());
        let stalled = periodic && silent > expect.stall_after;
        if stalled {
            figure.push_str(&format!(", then nothing for the last {:.1} s: stalled", silent.as_secs_f64()));
        }
        let verdict = if kind == "undecodable" || periodic && rate < expect.min_rate_hz || stalled { Verdict::Fail } else { Verdict::Pass };
        checks.push(check(format!("rate {key}"), verdict, figure));
    }
    match (probe, seen.probe_seen) {
        (None, _) => {}
        (Some(false), _) => checks.push(check("access control", Verdict::Warn, "not checked: the doctor's own subscription never reached its probe session")),
        (Some(true), true) => checks.push(check(
            "access control",
            Verdict::Fail,
            "a put on the planner's status key from this login reached a subscriber: the router lets anyone publish",
        )),
        (Some(true), false) => checks.push(check(
            "access control",
            Verdict::Pass,
            "a put on the planner's status key from this login was not delivered within the window",
        )),
    }
    match &seen.robot {
        Some(state) => {
            let verdict = match state.mode {
                RobotMode::Running | RobotMode::Idle => Verdict::Pass,
                RobotMode::EmergencyStopped => Verdict::Warn,
                RobotMode::Disconnected => Verdict::Fail,
            };
            let s = &state.safety;
            checks.push(check(
                format!("robot {}", state.robot),
                verdict,
                format!(
                    "{:?} at {:.3?} m; clamped {}, expired {}, rejected {}, watchdog {}, unauthorised {}, e-stops {}",
                    state.mode, state.position_m, s.clamped, s.expired, s.rejected, s.watchdog, s.unauthorised, s.estops
                ),
            ));
        }
        None => checks.push(check("robot", Verdict::Fail, "no robot state")),
    }
    let mut cameras: BTreeMap<&str, Vec<&Observation>> = BTreeMap::new();
    for obs in &seen.observations {
        cameras.entry(obs.camera.as_str()).or_default().push(obs);
    }
    for (camera, obs) in cameras {
        let usable = obs.iter().filter(|o| o.usable).count();
        let visible = obs.iter().map(|o| o.visible_fraction()).sum::<f64>() / obs.len() as f64;
        let last = obs.last().map_or((0, 0), |o| (o.points.len(), o.features.len()));
        let verdict = if usable == 0 { Verdict::Fail } else if usable < obs.len() { Verdict::Warn } else { Verdict::Pass };
        checks.push(check(
            format!("camera {camera}"),
            verdict,
            format!(
                "{usable} of {} observations usable, {:.0} % of points seen, {} points, {} features",
                obs.len(),
                100.0 * visible,
                last.0,
                last.1
            ),
        ));
    }
    Report { cell: cell.to_string(), window_s: elapsed.as_secs_f64(), checks }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    /// The verdict on one observation key that carried 20 Hz for `publishing` of a 3 s window.
    fn observation_rate(publishing: Duration) -> Check {
        let cell = CellId::new("c").unwrap();
        let key = keys::observation(&cell, &shapeservo_protocol::CameraId::new("d455").unwrap()).unwrap().to_string();
        let mut seen = Seen::default();
        let mut window = RateWindow::new(1000);
        let mut at = Duration::ZERO;
        for seq in 0u64.. {
            if at > publishing {
                break;
            }
            window.record(at, Some(seq));
            at += Duration::from_millis(50);
        }
        seen.rates.insert(key.clone(), window);
        seen.kinds.insert(key.clone(), Some(MessageKind::Observation));
        let report = judge(&cell, &Expectations::default(), &seen, &BTreeMap::new(), None, Duration::from_secs(3));
        report.checks.into_iter().find(|c| c.check == format!("rate {key}")).unwrap()
    }

    #[test]
    fn a_key_that_stops_part_way_through_the_window_is_failed_as_stalled() {
        // Its rate over what did arrive is still 20 Hz: only its silence gives it away.
        let stalled = observation_rate(Duration::from_millis(1500));
        assert_eq!(stalled.verdict, Verdict::Fail, "{stalled:?}");
        assert!(stalled.figure.contains("20.00 Hz") && stalled.figure.contains("stalled"), "{stalled:?}");
        // Silent for less than the stall limit at the end of the window: a pass.
        let steady = observation_rate(Duration::from_millis(2950));
        assert_eq!(steady.verdict, Verdict::Pass, "{steady:?}");
    }
}
