//! Teaching the workspace box by hand: while the arm is in freedrive, an observer RTDE
//! session records every TCP position the controller streams, and the box is their
//! extent, shrunk by a margin.
//!
//! The box is in the base frame, like the robot edge's `safety.workspace`, because
//! it is read from `actual_TCP_pose`, the position the governor checks.

use super::client::RtdeClient;
use crate::config::{RtdeConfig, WorkspaceBox};
use crate::error::RobotError;

/// The extent of the TCP positions seen so far.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct TaughtExtent {
    /// Smallest coordinate seen on each axis (m).
    pub min_m: [f64; 3],
    /// Largest coordinate seen on each axis (m).
    pub max_m: [f64; 3],
    /// Positions seen.
    pub samples: u64,
}

impl Default for TaughtExtent {
    fn default() -> Self {
        Self { min_m: [f64::INFINITY; 3], max_m: [f64::NEG_INFINITY; 3], samples: 0 }
    }
}

const AXES: [&str; 3] = ["x", "y", "z"];

impl TaughtExtent {
    /// Widens the extent to take in `position_m` (non-finite positions are refused
    /// by the client before they get here).
    pub fn observe(&mut self, position_m: [f64; 3]) {
        for (i, p) in position_m.into_iter().enumerate() {
            self.min_m[i] = self.min_m[i].min(p);
            self.max_m[i] = self.max_m[i].max(p);
        }
        self.samples += 1;
    }

    /// The span on each axis (m); zero before any sample.
    pub fn span_m(&self) -> [f64; 3] {
        std::array::from_fn(|i| if self.samples == 0 { 0.0 } else { self.max_m[i] - self.min_m[i] })
    }

    /// The workspace box: the extent shrunk by `margin_m` on every side. Refused, naming
    /// the axis, when the arm was moved less than `min_span_m` + 2·margin along one,
    /// because a box that thin is the arm held still, not a workspace.
    pub fn to_box(&self, margin_m: f64, min_span_m: f64) -> Result<WorkspaceBox, RobotError> {
        if !(margin_m.is_finite() && margin_m >= 0.0 && min_span_m.is_finite() && min_span_m > 0.0) {
            return Err(RobotError::InvalidConfig(format!(
                "the margin ({margin_m} m) must be ≥ 0 and the smallest span ({min_span_m} m) > 0"
            )));
        }
        if self.samples < 2 {
            return Err(RobotError::InvalidConfig(format!(
                "{} TCP position(s) recorded: move the arm through the workspace while it is taught",
                self.samples
            )));
        }
        let span = self.span_m();
        for (axis, s) in AXES.iter().zip(span) {
            if s < min_span_m + 2.0 * margin_m {
                return Err(RobotError::InvalidConfig(format!(
                    "the arm moved {:.1} mm along {axis}, under the {:.1} mm a box needs with a {:.1} mm margin: \
                     move it to the workspace's lowest and highest {axis} too",
                    1e3 * s,
                    1e3 * (min_span_m + 2.0 * margin_m),
                    1e3 * margin_m
                )));
            }
        }
        let workspace = WorkspaceBox {
            min_m: std::array::from_fn(|i| self.min_m[i] + margin_m),
            max_m: std::array::from_fn(|i| self.max_m[i] - margin_m),
        };
        workspace.validate()?;
        Ok(workspace)
    }
}

/// Records the TCP positions over an observer session until `keep_going` says stop,
/// then reads once more, so that every state the controller sent before that moment
/// is counted (the stream is ordered, and the last read waits for a newer package).
/// `keep_going` sees the extent after every read (about every `io_timeout_s` at most).
pub fn record_extent(config: &RtdeConfig, mut keep_going: impl FnMut(&TaughtExtent) -> bool) -> Result<TaughtExtent, RobotError> {
    let mut client = RtdeClient::connect_observer(config)?;
    let mut extent = TaughtExtent::default();
    loop {
        let more = keep_going(&extent);
        client.receive_latest()?;
        for state in client.take_states() {
            let p = state.position_m();
            extent.observe([p.x, p.y, p.z]);
        }
        if !more {
            return Ok(extent);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_box_is_the_extent_shrunk_by_the_margin_and_a_thin_one_is_refused() {
        let mut extent = TaughtExtent::default();
        assert!(extent.to_box(0.0, 0.02).unwrap_err().to_string().contains("0 TCP position"));
        for p in [[-0.6, -0.3, 0.05], [-0.3, 0.3, 0.45], [-0.5, 0.0, 0.2]] {
            extent.observe(p);
        }
        let b = extent.to_box(0.01, 0.02).unwrap();
        assert_eq!(b.min_m.map(|v| (v * 1e6).round() / 1e6), [-0.59, -0.29, 0.06]);
        assert_eq!(b.max_m.map(|v| (v * 1e6).round() / 1e6), [-0.31, 0.29, 0.44]);

        let mut flat = TaughtExtent::default();
        flat.observe([0.0, 0.0, 0.100]);
        flat.observe([0.2, 0.2, 0.103]);
        let err = flat.to_box(0.0, 0.02).unwrap_err().to_string();
        assert!(err.contains("3.0 mm along z"), "{err}");
        assert!(flat.to_box(-0.01, 0.02).is_err());
    }
}
