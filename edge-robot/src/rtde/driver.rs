//! [`RobotDriver`] for a Universal Robots arm over RTDE, with reconnect and
//! back-off. It never stores a velocity to replay: after any link failure
//! the next session starts with the registers at "stop", and motion needs a
//! fresh `apply_velocity`.

use nalgebra::Vector3;

use super::client::{RtdeClient, UrState};
use crate::clock::Clock;
use crate::config::RtdeConfig;
use crate::driver::RobotDriver;
use crate::error::RobotError;

#[derive(Debug)]
enum Link {
    Up(Box<RtdeClient>),
    /// Waiting to retry; `attempts` failed so far.
    Down { next_attempt_s: f64, backoff_s: f64, attempts: u32 },
    /// Gave up; only [`UrRtdeDriver::reset_link`] leaves this state.
    Failed { attempts: u32 },
}

/// Link statistics, for status and tests.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct LinkStats {
    /// Successful connections, the first one included.
    pub connects: u64,
    /// Sessions that ended with an error.
    pub disconnects: u64,
    /// Reconnect attempts that failed.
    pub failed_attempts: u64,
}

/// Universal Robots driver. Generic over the clock so that back-off can be
/// tested without sleeping.
#[derive(Debug)]
pub struct UrRtdeDriver<C: Clock> {
    config: RtdeConfig,
    clock: C,
    link: Link,
    heartbeat: i32,
    last_state: Option<UrState>,
    /// The session (`stats.connects`) `last_state` came from, and the reads in a row
    /// whose timestamp did not advance.
    watched: Option<(u64, u32)>,
    stats: LinkStats,
}

impl<C: Clock> UrRtdeDriver<C> {
    /// Connects and completes the handshake; the first connection must
    /// succeed, so that a misconfigured node fails at start-up.
    pub fn connect(config: RtdeConfig, clock: C) -> Result<Self, RobotError> {
        config.validate()?;
        let client = RtdeClient::connect(&config)?;
        Ok(Self {
            config,
            clock,
            link: Link::Up(Box::new(client)),
            heartbeat: 0,
            last_state: None,
            watched: None,
            stats: LinkStats { connects: 1, ..LinkStats::default() },
        })
    }

    /// Latest controller state received.
    pub fn last_state(&self) -> Option<UrState> {
        self.last_state
    }

    /// Whether a session is up.
    pub fn is_connected(&self) -> bool {
        matches!(self.link, Link::Up(_))
    }

    /// Whether the driver has given up reconnecting.
    pub fn has_failed(&self) -> bool {
        matches!(self.link, Link::Failed { .. })
    }

    /// Connection counts.
    pub fn stats(&self) -> LinkStats {
        self.stats
    }

    /// The live session, if any (controller version, frequency).
    pub fn client(&self) -> Option<&RtdeClient> {
        match &self.link {
            Link::Up(c) => Some(c),
            _ => None,
        }
    }

    /// Leaves the failed state and schedules an immediate reconnect. Meant
    /// for an operator action, never called automatically.
    pub fn reset_link(&mut self) {
        if !self.is_connected() {
            self.link = Link::Down {
                next_attempt_s: self.clock.now_s(),
                backoff_s: self.config.reconnect.initial_backoff_s,
                attempts: 0,
            };
        }
    }

    fn drop_link(&mut self, error: &RobotError) {
        tracing::warn!(%error, "RTDE session lost");
        self.stats.disconnects += 1;
        self.link = if self.config.reconnect.max_attempts == 0 {
            Link::Failed { attempts: 0 }
        } else {
            Link::Down {
                next_attempt_s: self.clock.now_s() + self.config.reconnect.initial_backoff_s,
                backoff_s: self.config.reconnect.initial_backoff_s,
                attempts: 0,
            }
        };
    }

    /// Returns the live session, reconnecting first if the back-off allows.
    fn session(&mut self) -> Result<&mut RtdeClient, RobotError> {
        if let Link::Down { next_attempt_s, backoff_s, attempts } = self.link {
            if self.clock.now_s() < next_attempt_s {
                return Err(RobotError::Disconnected { attempts });
            }
            match RtdeClient::connect(&self.config) {
                Ok(client) => {
                    tracing::info!(attempts, "RTDE session re-established");
                    self.stats.connects += 1;
                    self.link = Link::Up(Box::new(client));
                }
                Err(error) => {
                    self.stats.failed_attempts += 1;
                    let attempts = attempts + 1;
                    tracing::warn!(%error, attempts, "RTDE reconnect failed");
                    self.link = if attempts >= self.config.reconnect.max_attempts {
                        Link::Failed { attempts }
                    } else {
                        let next = (backoff_s * 2.0).min(self.config.reconnect.max_backoff_s);
                        Link::Down {
                            next_attempt_s: self.clock.now_s() + backoff_s,
                            backoff_s: next,
                            attempts,
                        }
                    };
                    return Err(match self.link {
                        Link::Failed { attempts } => RobotError::LinkFailed { attempts },
                        _ => RobotError::Disconnected { attempts },
                    });
                }
            }
        }
        match &mut self.link {
            Link::Up(client) => Ok(client),
            Link::Failed { attempts } => Err(RobotError::LinkFailed { attempts: *attempts }),
            Link::Down { attempts, .. } => Err(RobotError::Disconnected { attempts: *attempts }),
        }
    }

    fn with_session<T>(
        &mut self,
        f: impl FnOnce(&mut RtdeClient) -> Result<T, RobotError>,
    ) -> Result<T, RobotError> {
        let result = f(self.session()?);
        if let Err(error) = &result
            && is_link_error(error)
        {
            self.drop_link(error);
        }
        result
    }

    fn next_heartbeat(&mut self) -> i32 {
        // Positive and changing every tick; the URScript program treats 0 as
        // stop and an unchanged value as a silent client.
        self.heartbeat = if self.heartbeat >= i32::MAX - 1 { 1 } else { self.heartbeat + 1 };
        self.heartbeat
    }
}

/// Errors after which the session cannot be trusted any more. A controller
/// that is merely not ready (protective stop, program stopped) keeps its
/// session.
fn is_link_error(error: &RobotError) -> bool {
    !matches!(error, RobotError::RobotNotReady { .. } | RobotError::NonFinite(_) | RobotError::PoseJump { .. })
}

/// Slack of the pose-jump check on top of speed × time (encoder noise, rounding), m.
const POSE_JUMP_SLACK_M: f64 = 0.002;

impl<C: Clock> UrRtdeDriver<C> {
    /// Checks a new state against the previous one of the same session: the controller
    /// clock must advance (within `stalled_reads` reads) and the TCP must not move
    /// farther than `max_tcp_speed_mps` allows.
    fn check_progress(&mut self, state: &UrState) -> Result<(), RobotError> {
        let session = self.stats.connects;
        let previous = match (self.watched, self.last_state) {
            (Some((s, _)), Some(previous)) if s == session => Some(previous),
            _ => None,
        };
        let Some(previous) = previous else {
            self.watched = Some((session, 0));
            return Ok(());
        };
        let dt_s = state.timestamp_s - previous.timestamp_s;
        if dt_s <= 0.0 {
            let reads = self.watched.map_or(0, |w| w.1) + 1;
            self.watched = Some((session, reads));
            if reads >= self.config.stalled_reads {
                return Err(RobotError::ControllerStalled { timestamp_s: state.timestamp_s, reads });
            }
            return Ok(());
        }
        self.watched = Some((session, 0));
        let jump_m = (state.position_m() - previous.position_m()).norm();
        let limit_m = self.config.max_tcp_speed_mps * dt_s + POSE_JUMP_SLACK_M;
        if jump_m > limit_m {
            return Err(RobotError::PoseJump { jump_m, dt_s, limit_m });
        }
        Ok(())
    }
}

impl<C: Clock> RobotDriver for UrRtdeDriver<C> {
    fn read_position(&mut self) -> Result<Vector3<f64>, RobotError> {
        let state = self.with_session(|c| c.receive_latest())?;
        let checked = self.check_progress(&state);
        self.last_state = Some(state);
        if let Err(error) = checked {
            // Stop first (while the session is up), then drop a stalled session.
            let _ = self.stop();
            if is_link_error(&error) {
                self.drop_link(&error);
            }
            return Err(error);
        }
        Ok(state.position_m())
    }

    fn apply_velocity(&mut self, u_mps: &Vector3<f64>, dt_s: f64) -> Result<(), RobotError> {
        if !u_mps.iter().all(|v| v.is_finite()) {
            return Err(RobotError::NonFinite("velocity"));
        }
        if !dt_s.is_finite() || dt_s <= 0.0 {
            return Err(RobotError::NonFinite("time step"));
        }
        let heartbeat = self.next_heartbeat();
        self.with_session(|c| {
            // Only a state of this session counts, never one from before a
            // reconnect.
            let Some(s) = c.latest() else {
                c.send_inputs(&Vector3::zeros(), 0)?;
                return Err(RobotError::Protocol("no controller state received yet".into()));
            };
            if !s.ready_to_move() {
                c.send_inputs(&Vector3::zeros(), 0)?;
                return Err(RobotError::RobotNotReady {
                    robot_mode: s.robot_mode,
                    safety_mode: s.safety_mode,
                    runtime_state: s.runtime_state,
                });
            }
            c.send_inputs(u_mps, heartbeat)
        })
    }

    fn stop(&mut self) -> Result<(), RobotError> {
        self.with_session(|c| c.send_inputs(&Vector3::zeros(), 0))
    }
}
