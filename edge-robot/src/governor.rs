//! The safety governor: a pure function of (limits, commands, measured
//! position, time) that decides the velocity the robot may actually follow.
//!
//! It trusts nobody. Whatever the planner sends, each tick's output satisfies,
//! per axis i, with δ = max_accel_mps2 · tick_period_s:
//!
//! 1. saturation, eq. (38): `|u_i| ≤ max_speed_mps[i]`;
//! 2. workspace, eq. (40): r + u·Δt stays in the box, and the speed towards
//!    each wall is low enough to stop at the wall with decelerations ≤ δ per
//!    tick (so reaching the boundary never needs a jump). With a latency budget
//!    L (`latency_budget_s`), each tick is taken to last Δt + L, and the wall is
//!    taken to be nearer by what the velocities already sent may still travel:
//!    L times the largest of them that may still be acting. A driver that starts
//!    each velocity up to L late, and holds it up to L past a late or missed
//!    tick, then keeps the TCP in the box;
//! 3. acceleration: |u_i − u_prev,i| ≤ δ;
//! 4. deadline: |u_i| ≤ max_accel_mps2 · (deadline − now), where the deadline
//!    is the earlier of the command's `valid_until_s` and its receipt time
//!    plus the watchdog period. Speed is brought down ahead of the deadline
//!    so that it is zero at the first tick at or after it, without exceeding
//!    the acceleration limit.
//!
//! Past its deadline a command's velocity is never used again: the target is
//! zero. The watchdog deadline can only move later with each new command, so
//! motion is always zero one watchdog period after the last accepted
//! command. A *new* command may carry a `valid_until_s` closer than the
//! current speed can be braked in; then the governor brakes at the
//! acceleration limit (counted as `deadline_braking`), which still ends the
//! motion by the deadline of the command before it.
//!
//! Commands must advance: a command whose `seq` is not above the last one accepted from
//! its sender is refused as stale (a duplicate, a reordered or a replayed command never
//! overrides a newer one). The record is cleared when the watchdog trips, so a planner
//! that restarts (and counts from zero again) is accepted after one watchdog period of
//! stillness; a command replayed after that has long passed its `valid_until_s`. An
//! emergency-stop reset clears it too.
//!
//! The emergency stop is the one exception to 3: it outputs zero at once and
//! asks the driver to stop with the controller's own deceleration.
//!
//! Position limits (1, 2) take precedence over acceleration (3), which takes
//! precedence over the deadline envelope (4). Position and acceleration can
//! only conflict if the robot did not move as commanded (it was pushed
//! outside the box, or its tracking lags), or, with a latency budget, when a
//! faster velocity sent a few ticks before still counts as acting; such ticks
//! are counted as `limit_conflicts`.

use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

use crate::config::SafetyConfig;
use crate::error::RobotError;

/// A velocity command as it arrives from the outside, before any check.
/// `velocity_mps` is a slice-like `Vec` on purpose: a wrong dimension is one
/// of the things the governor must catch.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct VelocityCommand {
    /// Planner's sequence number (tick k).
    pub seq: u64,
    /// Identity of the sender, checked when access control is on.
    pub sender: String,
    /// Linear TCP velocity in the robot base frame (m/s); must have 3 entries.
    pub velocity_mps: Vec<f64>,
    /// Time, on the edge's clock, after which the command must not be applied.
    pub valid_until_s: f64,
}

/// Why a command was not accepted.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum Rejection {
    /// The sender is not the allowed sender.
    Unauthorised,
    /// The emergency stop is latched; commands are dropped until reset.
    EStopLatched,
    /// The velocity does not have 3 entries.
    WrongDimension {
        /// Number of entries received.
        got: usize,
    },
    /// A velocity entry or `valid_until_s` is NaN or infinite.
    NonFinite,
    /// `valid_until_s` had already passed on arrival.
    AlreadyExpired,
    /// `seq` does not advance past the last command accepted from this sender.
    Stale {
        /// Sequence number received.
        seq: u64,
        /// The last one accepted from the sender.
        last: u64,
    },
    /// The edge's own clock gave a non-finite or decreasing time.
    ClockFault,
}

impl std::fmt::Display for Rejection {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Rejection::Unauthorised => write!(f, "sender is not authorised"),
            Rejection::EStopLatched => write!(f, "emergency stop is latched"),
            Rejection::WrongDimension { got } => write!(f, "velocity has {got} entries, expected 3"),
            Rejection::NonFinite => write!(f, "command contains NaN or Inf"),
            Rejection::AlreadyExpired => write!(f, "command expired before it arrived"),
            Rejection::Stale { seq, last } => {
                write!(f, "sequence number {seq} does not advance past {last}, the sender's last accepted")
            }
            Rejection::ClockFault => write!(f, "edge clock is non-finite or went backwards"),
        }
    }
}

/// Why a payload was refused before it could become a [`VelocityCommand`]:
/// the wire codec checks dimension and finiteness too, so a node that decodes
/// commands reports those refusals here to keep one set of counters.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum PayloadFault {
    /// A NaN or infinity in the velocity or the deadline.
    NonFinite,
    /// A velocity without exactly 3 entries.
    WrongDimension,
    /// Not a decodable command at all.
    Undecodable,
}

/// Something the governor did or saw, reported once in the tick it happened.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum SafetyEvent {
    /// A command was accepted.
    Accepted,
    /// A command was rejected for a non-finite value.
    RejectedNonFinite,
    /// A command was rejected for having the wrong dimension.
    RejectedWrongDimension,
    /// A payload on the command key could not be decoded at all (garbage,
    /// truncated, another message kind, unknown protocol version).
    RejectedUndecodable,
    /// A command from a sender other than the allowed one was ignored.
    Unauthorised,
    /// A command reached its `valid_until_s` (or arrived past it).
    Expired,
    /// A command's sequence number did not advance past its sender's last accepted one.
    RejectedStale,
    /// No command was accepted within the watchdog period.
    WatchdogTrip,
    /// The emergency stop was engaged.
    EStopEngaged,
    /// The emergency stop was reset.
    EStopReset,
    /// A command arrived while the emergency stop was latched.
    IgnoredDuringEStop,
    /// The commanded speed exceeded the saturation limit and was clamped.
    SpeedClamped,
    /// The command would have left the workspace (or not stopped in time
    /// before its wall) and was cut.
    WorkspaceClamped,
    /// The command changed faster than the acceleration limit allows.
    AccelLimited,
    /// Speed was reduced so that motion ends by the command's deadline.
    DeadlineBraking,
    /// Position and acceleration limits could not both hold (the robot did
    /// not move as commanded); the position limit won.
    LimitConflict,
    /// The edge clock was non-finite or went backwards; motion was stopped.
    ClockFault,
    /// The driver failed; motion was stopped and ramps again from zero.
    DriverFault,
}

/// Running totals of every safety event since start.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize, Deserialize)]
pub struct SafetyCounters {
    /// Governor ticks run.
    pub ticks: u64,
    /// Commands accepted.
    pub accepted: u64,
    /// Commands rejected for NaN/Inf.
    pub rejected_non_finite: u64,
    /// Commands rejected for a wrong dimension.
    pub rejected_wrong_dimension: u64,
    /// Payloads on the command key that could not be decoded at all.
    #[serde(default)]
    pub rejected_undecodable: u64,
    /// Commands from a sender that is not allowed.
    pub unauthorised: u64,
    /// Commands that expired, on arrival or while active.
    pub expired: u64,
    /// Commands refused because their sequence number did not advance (duplicates,
    /// reordered or replayed commands).
    #[serde(default)]
    pub rejected_stale: u64,
    /// Watchdog trips (one per silence, not per tick).
    pub watchdog_trips: u64,
    /// Emergency-stop engagements.
    pub estop_engaged: u64,
    /// Commands dropped because the emergency stop was latched.
    pub ignored_during_estop: u64,
    /// Ticks in which saturation clamped the command.
    pub speed_clamped: u64,
    /// Ticks in which the workspace limit cut the command.
    pub workspace_clamped: u64,
    /// Ticks in which the acceleration limit shaped the output.
    pub accel_limited: u64,
    /// Ticks in which the deadline envelope reduced the speed.
    pub deadline_braking: u64,
    /// Ticks in which position and acceleration limits conflicted.
    pub limit_conflicts: u64,
    /// Clock faults seen.
    pub clock_faults: u64,
    /// Driver faults reported by the node.
    pub driver_faults: u64,
}

impl SafetyCounters {
    /// Total commands rejected for their content or their sequence number (not counting
    /// unauthorised, e-stop-dropped or expired ones).
    pub fn rejected(&self) -> u64 {
        self.rejected_non_finite + self.rejected_wrong_dimension + self.rejected_undecodable + self.rejected_stale
    }
}

/// What the governor decided for one tick.
#[derive(Debug, Clone, PartialEq)]
pub struct GovernorOutput {
    /// Velocity the robot may follow for this tick (m/s).
    pub velocity_mps: Vector3<f64>,
    /// True when the driver must be stopped (emergency stop, clock fault)
    /// instead of being sent `velocity_mps`.
    pub hard_stop: bool,
    /// Sequence number of the command that shaped this output, if any.
    pub applied_seq: Option<u64>,
    /// Events since the previous tick, including those of `offer` calls.
    pub events: Vec<SafetyEvent>,
}

#[derive(Debug, Clone)]
struct ActiveCommand {
    seq: u64,
    velocity_mps: Vector3<f64>,
    valid_until_s: f64,
    received_s: f64,
    expiry_counted: bool,
}

/// See the module documentation.
#[derive(Debug, Clone)]
pub struct SafetyGovernor {
    config: SafetyConfig,
    active: Option<ActiveCommand>,
    last_receipt_s: Option<f64>,
    watchdog_tripped: bool,
    last_velocity_mps: Vector3<f64>,
    last_now_s: Option<f64>,
    estop: bool,
    counters: SafetyCounters,
    pending: Vec<SafetyEvent>,
    /// The last accepted `seq` of each sender, most recent last.
    sequences: Vec<(String, u64)>,
    /// The velocities output at the last ticks, with their tick times, as long as a
    /// driver within the latency budget may still be acting on them.
    sent: std::collections::VecDeque<(f64, Vector3<f64>)>,
}

/// Senders whose last sequence number is kept; the least recently accepted is forgotten
/// first, so that commands under many names cannot grow the record.
const MAX_TRACKED_SENDERS: usize = 8;

/// Relative safety margin on the braking envelopes, so that rounding can
/// never carry the position past a wall.
const ENVELOPE_MARGIN: f64 = 1e-9;

impl SafetyGovernor {
    /// A governor at rest. Fails if the config does not validate.
    pub fn new(config: SafetyConfig) -> Result<Self, RobotError> {
        config.validate()?;
        Ok(Self {
            config,
            active: None,
            last_receipt_s: None,
            watchdog_tripped: false,
            last_velocity_mps: Vector3::zeros(),
            last_now_s: None,
            estop: false,
            counters: SafetyCounters::default(),
            pending: Vec::new(),
            sequences: Vec::new(),
            sent: std::collections::VecDeque::new(),
        })
    }

    /// The limits in force.
    pub fn config(&self) -> &SafetyConfig {
        &self.config
    }

    /// Totals since start.
    pub fn counters(&self) -> &SafetyCounters {
        &self.counters
    }

    /// Whether the emergency stop is latched.
    pub fn estop_engaged(&self) -> bool {
        self.estop
    }

    /// The velocity output at the last tick.
    pub fn last_velocity_mps(&self) -> Vector3<f64> {
        self.last_velocity_mps
    }

    /// Latches the emergency stop. Works from any source: stopping is never
    /// subject to access control. The active command is discarded, so a reset
    /// never resumes an old command.
    pub fn engage_estop(&mut self) {
        if !self.estop {
            self.estop = true;
            self.counters.estop_engaged += 1;
            self.pending.push(SafetyEvent::EStopEngaged);
        }
        self.active = None;
        self.last_velocity_mps = Vector3::zeros();
    }

    /// Releases the emergency stop. Motion resumes only with a command
    /// accepted after this call, ramping from zero.
    /// Does nothing when the stop is not latched, so a stray reset cannot
    /// disturb motion in progress.
    pub fn reset_estop(&mut self) {
        if !self.estop {
            return;
        }
        self.estop = false;
        self.pending.push(SafetyEvent::EStopReset);
        self.active = None;
        // No watchdog runs until the next command, so a planner restarted during the stop
        // must be able to count from zero.
        self.sequences.clear();
        self.last_receipt_s = None;
        self.watchdog_tripped = false;
        self.last_velocity_mps = Vector3::zeros();
    }

    /// Events recorded since the last `step` (or the last call of this).
    pub fn take_events(&mut self) -> Vec<SafetyEvent> {
        std::mem::take(&mut self.pending)
    }

    /// Tells the governor that the robot was stopped behind its back (driver
    /// fault, reconnect): the next output ramps from zero.
    pub fn notify_motion_interrupted(&mut self) {
        self.counters.driver_faults += 1;
        self.pending.push(SafetyEvent::DriverFault);
        self.last_velocity_mps = Vector3::zeros();
    }

    /// Counts a command payload that was refused before it reached
    /// [`offer`](Self::offer). The active command is untouched: a bad
    /// payload never changes what the robot does.
    pub fn record_payload_fault(&mut self, fault: PayloadFault) {
        let (counter, event) = match fault {
            PayloadFault::NonFinite => {
                (&mut self.counters.rejected_non_finite, SafetyEvent::RejectedNonFinite)
            }
            PayloadFault::WrongDimension => {
                (&mut self.counters.rejected_wrong_dimension, SafetyEvent::RejectedWrongDimension)
            }
            PayloadFault::Undecodable => {
                (&mut self.counters.rejected_undecodable, SafetyEvent::RejectedUndecodable)
            }
        };
        *counter += 1;
        self.pending.push(event);
    }

    /// Counts a command from a sender that is not allowed, refused before it
    /// reached [`offer`](Self::offer) (the node checks the sender on receipt,
    /// so that a flood from elsewhere cannot crowd out the planner's commands).
    pub fn record_unauthorised(&mut self) {
        self.counters.unauthorised += 1;
        self.pending.push(SafetyEvent::Unauthorised);
    }

    /// Time of the last tick, if any; offers must not be stamped earlier.
    pub fn last_tick_s(&self) -> Option<f64> {
        self.last_now_s
    }

    /// Checks a command and, if it passes, makes it the active one. Checks in
    /// order: sender, emergency stop, dimension, finiteness, clock, expiry, sequence.
    pub fn offer(&mut self, now_s: f64, command: &VelocityCommand) -> Result<(), Rejection> {
        if let Some(allowed) = &self.config.allowed_sender
            && command.sender != *allowed
        {
            self.counters.unauthorised += 1;
            self.pending.push(SafetyEvent::Unauthorised);
            return Err(Rejection::Unauthorised);
        }
        if self.estop {
            self.counters.ignored_during_estop += 1;
            self.pending.push(SafetyEvent::IgnoredDuringEStop);
            return Err(Rejection::EStopLatched);
        }
        if command.velocity_mps.len() != 3 {
            self.counters.rejected_wrong_dimension += 1;
            self.pending.push(SafetyEvent::RejectedWrongDimension);
            return Err(Rejection::WrongDimension { got: command.velocity_mps.len() });
        }
        if !command.velocity_mps.iter().all(|v| v.is_finite()) || !command.valid_until_s.is_finite()
        {
            self.counters.rejected_non_finite += 1;
            self.pending.push(SafetyEvent::RejectedNonFinite);
            return Err(Rejection::NonFinite);
        }
        if !now_s.is_finite() || self.last_now_s.is_some_and(|last| now_s < last) {
            self.counters.clock_faults += 1;
            self.pending.push(SafetyEvent::ClockFault);
            return Err(Rejection::ClockFault);
        }
        if command.valid_until_s <= now_s {
            self.counters.expired += 1;
            self.pending.push(SafetyEvent::Expired);
            return Err(Rejection::AlreadyExpired);
        }
        let known = self.sequences.iter().position(|(sender, _)| *sender == command.sender);
        if let Some(i) = known {
            let last = self.sequences[i].1;
            if command.seq <= last {
                self.counters.rejected_stale += 1;
                self.pending.push(SafetyEvent::RejectedStale);
                return Err(Rejection::Stale { seq: command.seq, last });
            }
            self.sequences.remove(i);
        } else if self.sequences.len() >= MAX_TRACKED_SENDERS {
            self.sequences.remove(0);
        }
        self.sequences.push((command.sender.clone(), command.seq));
        let v = &command.velocity_mps;
        self.active = Some(ActiveCommand {
            seq: command.seq,
            velocity_mps: Vector3::new(v[0], v[1], v[2]),
            valid_until_s: command.valid_until_s,
            received_s: now_s,
            expiry_counted: false,
        });
        self.last_receipt_s = Some(now_s);
        self.watchdog_tripped = false;
        self.counters.accepted += 1;
        self.pending.push(SafetyEvent::Accepted);
        Ok(())
    }

    /// Decides the velocity for the tick starting at `now_s`, with the TCP
    /// measured at `position_m`.
    pub fn step(&mut self, now_s: f64, position_m: &Vector3<f64>) -> GovernorOutput {
        self.counters.ticks += 1;
        let clock_ok = now_s.is_finite() && self.last_now_s.is_none_or(|last| now_s >= last);
        if !clock_ok || !position_m.iter().all(|v| v.is_finite()) {
            // Without a trustworthy time or position no limit can be checked.
            self.counters.clock_faults += 1;
            self.pending.push(SafetyEvent::ClockFault);
            self.active = None;
            return self.hard_stop_output();
        }
        self.last_now_s = Some(now_s);
        if self.estop {
            self.in_flight(now_s);
            self.record_sent(now_s, Vector3::zeros());
            return self.hard_stop_output();
        }

        let wd = self.config.watchdog_period_s;
        if let Some(receipt) = self.last_receipt_s
            && !self.watchdog_tripped
            && now_s >= receipt + wd
        {
            self.watchdog_tripped = true;
            self.counters.watchdog_trips += 1;
            self.pending.push(SafetyEvent::WatchdogTrip);
            // A restarted planner counts from zero again.
            self.sequences.clear();
        }

        // Target velocity and the deadline by which motion must have ended.
        let mut target = Vector3::zeros();
        let mut deadline_s = now_s; // no command: envelope is zero
        let mut applied_seq = None;
        if let Some(cmd) = self.active.as_mut() {
            if now_s >= cmd.valid_until_s {
                if !cmd.expiry_counted {
                    cmd.expiry_counted = true;
                    self.counters.expired += 1;
                    self.pending.push(SafetyEvent::Expired);
                }
            } else if now_s < cmd.received_s + wd {
                target = cmd.velocity_mps;
                deadline_s = cmd.valid_until_s.min(cmd.received_s + wd);
                applied_seq = Some(cmd.seq);
            }
        }

        let in_flight = self.in_flight(now_s);
        let velocity = self.shape(target, deadline_s - now_s, position_m, &in_flight);
        self.last_velocity_mps = velocity;
        self.record_sent(now_s, velocity);
        GovernorOutput {
            velocity_mps: velocity,
            hard_stop: false,
            applied_seq,
            events: std::mem::take(&mut self.pending),
        }
    }

    /// The largest velocity towards each wall, (+, −) per axis, that a driver within the
    /// latency budget may still be acting on at `now_s`. A velocity sent at tick j acts
    /// until the next one reaches the driver, at most the budget after tick j + 1; the
    /// last one sent may act on in any case.
    fn in_flight(&mut self, now_s: f64) -> [(f64, f64); 3] {
        let budget = self.config.latency_budget_s;
        while self.sent.len() >= 2 && self.sent[1].0 <= now_s - budget {
            self.sent.pop_front();
        }
        let mut most = [(0.0f64, 0.0f64); 3];
        for (_, v) in &self.sent {
            for (i, m) in most.iter_mut().enumerate() {
                *m = (m.0.max(v[i]), m.1.max(-v[i]));
            }
        }
        most
    }

    fn record_sent(&mut self, now_s: f64, velocity: Vector3<f64>) {
        if self.config.latency_budget_s > 0.0 {
            self.sent.push_back((now_s, velocity));
        }
    }

    fn hard_stop_output(&mut self) -> GovernorOutput {
        self.last_velocity_mps = Vector3::zeros();
        GovernorOutput {
            velocity_mps: Vector3::zeros(),
            hard_stop: true,
            applied_seq: None,
            events: std::mem::take(&mut self.pending),
        }
    }

    /// Applies limits 1–4 of the module documentation, axis by axis.
    fn shape(&mut self, target: Vector3<f64>, time_left_s: f64, r: &Vector3<f64>, in_flight: &[(f64, f64); 3]) -> Vector3<f64> {
        let dt = self.config.tick_period_s;
        let budget = self.config.latency_budget_s;
        // How long a tick's velocity may act.
        let hold = dt + budget;
        let a_max = self.config.max_accel_mps2;
        let delta = self.config.max_delta_v_mps();
        let lo_box = self.config.workspace.min_m;
        let hi_box = self.config.workspace.max_m;
        let envelope = (a_max * time_left_s.max(0.0)) * (1.0 - ENVELOPE_MARGIN);

        let (mut speed, mut workspace, mut accel, mut deadline, mut conflict) =
            (false, false, false, false, false);
        let mut out = Vector3::zeros();
        for i in 0..3 {
            let v_max = self.config.max_speed_mps[i];
            // Limits 1 and 2 (position safety): always contain 0.
            let (towards_hi, towards_lo) = in_flight[i];
            let up = v_max.min(brake_speed(hi_box[i] - r[i] - budget * towards_hi, delta, hold));
            let down = v_max.min(brake_speed(r[i] - lo_box[i] - budget * towards_lo, delta, hold));
            let hard = (-down, up);
            // Limit 3.
            let prev = self.last_velocity_mps[i];
            let accel_band = (prev - delta, prev + delta);
            // Limit 4: always contains 0.
            let time_band = (-envelope, envelope);

            let (after_accel, c1) = intersect_or_nearest(hard, accel_band);
            let (allowed, braking_at_limit) = intersect_or_nearest(after_accel, time_band);
            conflict |= c1;

            let want = target[i];
            speed |= want.abs() > v_max;
            let saturated = want.clamp(-v_max, v_max);
            workspace |= saturated > up || saturated < -down;
            accel |= want > accel_band.1 || want < accel_band.0;
            deadline |= braking_at_limit || (want != 0.0 && want.abs() > envelope);
            out[i] = want.clamp(allowed.0, allowed.1);
        }

        let mut flag = |on: bool, counter: fn(&mut SafetyCounters) -> &mut u64, ev| {
            if on {
                *counter(&mut self.counters) += 1;
                self.pending.push(ev);
            }
        };
        flag(speed, |c| &mut c.speed_clamped, SafetyEvent::SpeedClamped);
        flag(workspace, |c| &mut c.workspace_clamped, SafetyEvent::WorkspaceClamped);
        flag(accel && out != target, |c| &mut c.accel_limited, SafetyEvent::AccelLimited);
        flag(deadline, |c| &mut c.deadline_braking, SafetyEvent::DeadlineBraking);
        flag(conflict, |c| &mut c.limit_conflicts, SafetyEvent::LimitConflict);
        out
    }
}

/// Intersection of two intervals; when it is empty, the point of `primary`
/// nearest to `secondary` (as a degenerate interval) and `true`.
fn intersect_or_nearest(primary: (f64, f64), secondary: (f64, f64)) -> ((f64, f64), bool) {
    let lo = primary.0.max(secondary.0);
    let hi = primary.1.min(secondary.1);
    if lo <= hi {
        ((lo, hi), false)
    } else if secondary.1 < primary.0 {
        ((primary.0, primary.0), true)
    } else {
        ((primary.1, primary.1), true)
    }
}

/// Largest speed towards a wall `distance_m` away such that, moving this tick
/// at that speed and then decelerating by `delta` per tick, each tick lasting at
/// most `dt` seconds, the TCP stops at or before the wall.
///
/// The distance covered is S(v) = Δt · Σ_{j≥0} max(v − jδ, 0). S is the
/// maximum of the lines S_n(v) = Δt·((n+1)v − δ·n(n+1)/2), so the largest v
/// with S(v) ≤ d is the minimum over n of the roots v_n of S_n(v) = d; only
/// n near √(2d/(Δt·δ)) matter, and taking the minimum over a few neighbours
/// makes the result robust to rounding in that estimate.
fn brake_speed(distance_m: f64, delta: f64, dt: f64) -> f64 {
    if distance_m <= 0.0 {
        // On or beyond the wall: no motion towards it.
        return 0.0;
    }
    let x = distance_m / (dt * delta);
    let n_est = ((1.0 + 8.0 * x).sqrt() - 1.0) / 2.0;
    let n0 = n_est.floor().max(0.0);
    let mut best = f64::INFINITY;
    for n in [n0 - 1.0, n0, n0 + 1.0] {
        if n < 0.0 {
            continue;
        }
        let v_n = (distance_m / dt + delta * n * (n + 1.0) / 2.0) / (n + 1.0);
        best = best.min(v_n);
    }
    best * (1.0 - ENVELOPE_MARGIN)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn brake_speed_lets_the_tcp_stop_exactly_at_the_wall() {
        let (delta, dt) = (0.001, 0.1);
        for d in [1e-6, 1e-4, 0.00035, 0.001, 0.0123, 0.5] {
            let v = brake_speed(d, delta, dt);
            // Simulate full braking from v.
            let (mut pos, mut u) = (0.0, v);
            while u > 0.0 {
                pos += u * dt;
                u -= delta;
            }
            assert!(pos <= d, "d={d} v={v} overshoots to {pos}");
            // And it is tight: 1 % more speed overshoots (for d large enough
            // that the margin does not dominate).
            let (mut pos2, mut u2) = (0.0, v * 1.01);
            while u2 > 0.0 {
                pos2 += u2 * dt;
                u2 -= delta;
            }
            assert!(pos2 > d, "d={d}: envelope {v} is not tight");
        }
        assert_eq!(brake_speed(0.0, delta, dt), 0.0);
        assert_eq!(brake_speed(-1.0, delta, dt), 0.0);
    }

    #[test]
    fn nearest_point_when_intervals_do_not_meet() {
        assert_eq!(intersect_or_nearest((-1.0, 1.0), (0.5, 2.0)), ((0.5, 1.0), false));
        assert_eq!(intersect_or_nearest((-1.0, 0.0), (0.5, 2.0)), ((0.0, 0.0), true));
        assert_eq!(intersect_or_nearest((0.0, 1.0), (-3.0, -2.0)), ((0.0, 0.0), true));
    }
}
