//! Training transitions from a cell's recording (`shapeservo train --data run.mcap`).
//!
//! Any MCAP file of `shapeservo record` holds what the SPN learns from: the camera's
//! observations (c_k) and the robot's states (r_k). A transition is two observations in
//! a row (sequence numbers k and k + 1) that both saw the whole object, measured, not
//! filled: usable, every point visible, `filled_from` none. r_k is the robot position
//! last received before observation k, and u_k the robot's displacement from that state
//! to the one before observation k + 1, over the robot edge's own time between the two
//! (one clock, whatever the machines' clocks). So a recording of babbling, of the planner
//! servoing, or of the arm moved by hand in freedrive with the camera on all give data.

use anyhow::{Context, bail, ensure};
use nalgebra::{Point3, Vector3};
use shapeservo_protocol::{FilledFrom, MessageKind, Observation, RobotState, decode, peek_kind};
use shapeservo_sim::BabbleSample;

use crate::record::Recorded;

/// What a recording gave.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Extracted {
    /// The transitions, in recording order.
    pub samples: Vec<BabbleSample>,
    /// Observations of the camera read.
    pub observations: usize,
    /// Of those, the ones that were measured in full (usable, all visible, not filled).
    pub clear_observations: usize,
    /// Robot states of the robot read.
    pub robot_states: usize,
    /// Pairs of clear observations in a row left out: no robot state between them, or
    /// a robot clock that did not advance.
    pub pairs_without_motion: usize,
}

/// The transitions of `recorded` for `camera` and `robot` (each may be left out when the
/// recording holds only one).
pub fn transitions(recorded: &[Recorded], camera: Option<&str>, robot: Option<&str>) -> anyhow::Result<Extracted> {
    // (log time, message) in file order, one camera's and one robot's.
    let mut observations: Vec<(u64, Observation)> = Vec::new();
    let mut states: Vec<(u64, RobotState)> = Vec::new();
    let (mut cameras, mut robots) = (std::collections::BTreeSet::new(), std::collections::BTreeSet::new());
    for m in recorded {
        match peek_kind(&m.payload) {
            Ok(MessageKind::Observation) => {
                let obs: Observation = decode(&m.payload).with_context(|| format!("an observation on {}", m.key))?;
                cameras.insert(obs.camera.to_string());
                if camera.is_none_or(|c| obs.camera.as_str() == c) {
                    observations.push((m.log_time_ns, obs));
                }
            }
            Ok(MessageKind::RobotState) => {
                let state: RobotState = decode(&m.payload).with_context(|| format!("a robot state on {}", m.key))?;
                robots.insert(state.robot.to_string());
                if robot.is_none_or(|r| state.robot.as_str() == r) {
                    states.push((m.log_time_ns, state));
                }
            }
            _ => {}
        }
    }
    for (what, seen, chosen, flag) in [("cameras", &cameras, camera, "--camera"), ("robots", &robots, robot, "--robot")] {
        if chosen.is_none() && seen.len() > 1 {
            bail!("the recording holds {} {what} ({}): choose one with {flag}", seen.len(), seen.iter().cloned().collect::<Vec<_>>().join(", "));
        }
    }
    ensure!(!observations.is_empty(), "the recording holds no observation{}", camera.map(|c| format!(" of camera {c}")).unwrap_or_default());
    ensure!(!states.is_empty(), "the recording holds no robot state{}", robot.map(|r| format!(" of robot {r}")).unwrap_or_default());

    let clear = |o: &Observation| o.usable && o.filled_from == FilledFrom::None && !o.visible.is_empty() && o.visible.iter().all(|v| *v);
    // The robot state last received before `t` (states are in receive order).
    let state_before = |t: u64| -> Option<&RobotState> {
        let i = states.partition_point(|(received, _)| *received <= t);
        i.checked_sub(1).map(|i| &states[i].1)
    };
    let mut out = Extracted {
        samples: Vec::new(),
        observations: observations.len(),
        clear_observations: observations.iter().filter(|(_, o)| clear(o)).count(),
        robot_states: states.len(),
        pairs_without_motion: 0,
    };
    // The point count of the measured shapes (an unusable observation may carry none).
    let Some(n) = observations.iter().find(|(_, o)| clear(o)).map(|(_, o)| o.points.len()) else {
        bail!(
            "none of the recording's {} observations was measured in full (usable, every point visible, not filled)",
            observations.len()
        );
    };
    for pair in observations.windows(2) {
        let ((t0, o0), (t1, o1)) = (&pair[0], &pair[1]);
        if o1.header.seq != o0.header.seq + 1 || !clear(o0) || !clear(o1) {
            continue;
        }
        ensure!(
            o0.points.len() == n && o1.points.len() == n,
            "observation {} has {} points where the first had {n}: one recording, one object",
            if o0.points.len() == n { o1.header.seq } else { o0.header.seq },
            if o0.points.len() == n { o1.points.len() } else { o0.points.len() }
        );
        let (Some(s0), Some(s1)) = (state_before(*t0), state_before(*t1)) else {
            out.pairs_without_motion += 1;
            continue;
        };
        let dt_s = s1.header.stamp_ns.saturating_sub(s0.header.stamp_ns) as f64 * 1e-9;
        if dt_s <= 0.0 {
            out.pairs_without_motion += 1;
            continue;
        }
        let (r0, r1) = (Vector3::from(s0.position_m), Vector3::from(s1.position_m));
        let points = |o: &Observation| o.points.iter().map(|p| Point3::from(*p)).collect::<Vec<_>>();
        out.samples.push(BabbleSample {
            tick: o0.header.seq,
            c_k: points(o0),
            r_k: Point3::from(r0),
            u_k: (r1 - r0) / dt_s,
            c_next: points(o1),
            visible_k: o0.visible.clone(),
            visible_next: o1.visible.clone(),
        });
    }
    Ok(out)
}

/// Whether `bytes` start with MCAP's magic.
pub fn is_mcap(bytes: &[u8]) -> bool {
    bytes.starts_with(b"\x89MCAP0\r\n")
}
