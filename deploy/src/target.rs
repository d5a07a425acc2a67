//! The operator's target tools (`shapeservo target capture|set`).
//!
//! A target is taught by demonstration, as in the paper: put the object in the wanted
//! shape (by hand, or by jogging the arm), `capture` the camera edge's next clean
//! observation as s*, and the planner servoes back to it from wherever the object is
//! later. `capture --save FILE` keeps it as JSON; `set FILE` sends it again, and
//! `set --wait` follows the planner until it has converged on it. On the sim,
//! `demonstrate` does the operator's part offline: it moves the gripper of a copy of the
//! scenario's world and writes what the camera edge makes of the view there.

use std::time::Duration;

use anyhow::Context;
use serde::{Deserialize, Serialize};
use shapeservo_protocol::{
    CameraId, CellId, FeatureSpecRef, FilledFrom, Header, MessageKind, NodeId, Observation, PlannerState, PlannerStatus, Target,
    decode, encode, keys,
};

/// A target as a file: what `Target` carries, without the header.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TargetFile {
    pub feature_spec: FeatureSpecRef,
    pub features: Vec<f64>,
    /// The points s* was fitted from (camera frame, m), for display.
    #[serde(default)]
    pub points: Vec<[f64; 3]>,
    /// Convergence threshold on ‖s* − s_k‖; the planner's own when absent.
    #[serde(default)]
    pub tolerance: Option<f64>,
    /// The frame of `points` (the camera's unless said otherwise).
    #[serde(default)]
    pub frame: shapeservo_protocol::Frame,
}

impl TargetFile {
    /// The target message, validated as a receiver would.
    pub fn to_message(&self, seq: u64, sender: &NodeId) -> anyhow::Result<Target> {
        let target = Target {
            frame: self.frame,
            header: Header::new(MessageKind::Target, seq, sender.clone()),
            feature_spec: self.feature_spec,
            features: self.features.clone(),
            points: self.points.clone(),
            tolerance: self.tolerance,
        };
        // `encode` validates: dimensions, finite values, a positive tolerance.
        encode(&target).context("not a valid target")?;
        Ok(target)
    }

    /// The target of a shape given as points (camera frame, m), fitted with `spec`, which
    /// must be the camera edge's spec for the planner to accept it.
    pub fn from_points(
        spec: &shapeservo_shape::FeatureSpec,
        points: &[nalgebra::Point3<f64>],
        tolerance: Option<f64>,
    ) -> anyhow::Result<Self> {
        let fitted = crate::fit::resample_for(spec, points)?;
        let mut extractor = shapeservo_shape::FeatureExtractor::new(spec).context("cannot build the extractor")?;
        let features = extractor.features(&fitted).context("fit failed")?;
        let dim = u32::try_from(spec.feature_dim()).context("feature dimension")?;
        Ok(Self {
            feature_spec: FeatureSpecRef { hash: spec.spec_hash(), dim },
            features,
            points: fitted.iter().map(|p| [p.x, p.y, p.z]).collect(),
            tolerance,
            frame: shapeservo_protocol::Frame::Camera,
        })
    }

    /// The target of a clean observation: fully visible, not filled from anything.
    pub fn from_observation(obs: &Observation, tolerance: Option<f64>) -> anyhow::Result<Self> {
        anyhow::ensure!(obs.usable, "the observation is unusable (object not seen)");
        anyhow::ensure!(
            obs.filled_from == FilledFrom::None && obs.visible.iter().all(|v| *v),
            "the observation is partly hidden ({:.0} % seen); a target must be seen whole",
            100.0 * obs.visible_fraction()
        );
        Ok(Self { feature_spec: obs.feature_spec, features: obs.features.clone(), points: obs.points.clone(), tolerance, frame: obs.frame })
    }
}

/// Waits for the camera's next clean observation on `cell`/`camera` and makes it the
/// target. Observations that are hidden in part or filled are skipped (counted in the
/// error if none comes within `timeout`).
pub async fn capture(
    session: &zenoh::Session,
    cell: &CellId,
    camera: &CameraId,
    tolerance: Option<f64>,
    timeout: Duration,
) -> anyhow::Result<TargetFile> {
    let key = keys::observation(cell, camera)?;
    let sub = session.declare_subscriber(&key).await.map_err(|e| anyhow::anyhow!("cannot subscribe to {key}: {e}"))?;
    let deadline = tokio::time::Instant::now() + timeout;
    let (mut skipped, mut last_reason) = (0u64, String::from("no observation arrived"));
    loop {
        let sample = match tokio::time::timeout_at(deadline, sub.recv_async()).await {
            Ok(Ok(sample)) => sample,
            Ok(Err(_)) => anyhow::bail!("the subscription to {key} closed"),
            Err(_) => anyhow::bail!("no clean observation on {key} within {timeout:?}: {skipped} skipped, last: {last_reason}"),
        };
        match decode::<Observation>(&sample.payload().to_bytes()) {
            Err(e) => last_reason = format!("undecodable payload: {e}"),
            Ok(obs) => match TargetFile::from_observation(&obs, tolerance) {
                Ok(target) => return Ok(target),
                Err(e) => last_reason = e.to_string(),
            },
        }
        skipped += 1;
    }
}

/// Publishes `target` on the cell's target key, reliably.
pub async fn publish(session: &zenoh::Session, cell: &CellId, target: &Target) -> anyhow::Result<()> {
    let key = keys::target(cell)?;
    session
        .put(&key, encode(target)?)
        .congestion_control(zenoh::qos::CongestionControl::Block)
        .await
        .map_err(|e| anyhow::anyhow!("cannot publish on {key}: {e}"))
}

/// A sim target taught as an operator would: the gripper of a fresh copy of `scenario`'s
/// world moved by `offset_m`, and the camera edge's view of the object there (clear of
/// any occluder), with the camera edge configured for that scenario.
pub fn demonstrate(
    scenario: &shapeservo_sim::Scenario,
    offset_m: [f64; 3],
    period_s: f64,
    tolerance: Option<f64>,
) -> anyhow::Result<TargetFile> {
    let camera = shapeservo_edge_camera::node::NodeConfig::for_sim(scenario);
    let demo = shapeservo_cell::demonstrate(scenario, &camera, offset_m.into(), period_s)?;
    TargetFile::from_observation(&demo.target, tolerance)
}

/// How the planner took a target `send_and_wait` sent.
#[derive(Debug, Clone, PartialEq)]
pub struct TaskOutcome {
    /// From the first put to the first status working on it.
    pub taken_after: Duration,
    /// From the first put to the first converged status after that.
    pub converged_after: Duration,
    /// ‖s* − s_k‖ as the planner reported it then.
    pub error: Option<f64>,
}

/// Sends `target` until the planner works on it (exploring or servoing), then waits for
/// its converged status, `timeout` in all. A planner not yet subscribed misses a put, so
/// the target is sent again every `resend` until it is taken. The planner's status does
/// not name its target: one still servoing on an earlier target counts as working on
/// this one, which it takes over from the next tick.
pub async fn send_and_wait(
    session: &zenoh::Session,
    cell: &CellId,
    target: &Target,
    resend: Duration,
    timeout: Duration,
) -> anyhow::Result<TaskOutcome> {
    let status_key = keys::planner_status(cell)?;
    let statuses = session
        .declare_subscriber(&status_key)
        .await
        .map_err(|e| anyhow::anyhow!("cannot subscribe to {status_key}: {e}"))?;
    let started = tokio::time::Instant::now();
    let deadline = started + timeout;
    let mut next_put = started;
    let mut taken: Option<Duration> = None;
    let mut last: Option<PlannerStatus> = None;
    loop {
        if taken.is_none() && tokio::time::Instant::now() >= next_put {
            publish(session, cell, target).await?;
            next_put += resend;
        }
        let wake = if taken.is_none() { next_put.min(deadline) } else { deadline };
        let sample = match tokio::time::timeout_at(wake, statuses.recv_async()).await {
            Ok(Ok(sample)) => sample,
            Ok(Err(_)) => anyhow::bail!("the subscription to {status_key} closed"),
            Err(_) if wake < deadline => continue,
            Err(_) => {
                let what = if taken.is_some() { "did not converge" } else { "did not take the target" };
                let last = last.map_or("none".to_owned(), |s| format!("{:?}, error {:?}, fallback {:?}", s.state, s.error_norm, s.fallback));
                anyhow::bail!("the planner {what} within {timeout:?} (last status: {last})");
            }
        };
        let Ok(status) = decode::<PlannerStatus>(&sample.payload().to_bytes()) else { continue };
        let now = started.elapsed();
        match (taken, status.state) {
            (None, PlannerState::Exploring | PlannerState::Servoing) => taken = Some(now),
            (Some(taken_after), PlannerState::Converged) => {
                return Ok(TaskOutcome { taken_after, converged_after: now, error: status.error_norm });
            }
            _ => {}
        }
        last = Some(status);
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use shapeservo_shape::{FeatureSpec, ShapeKind};

    #[test]
    fn points_are_fitted_with_the_spec_and_make_a_valid_target() {
        let spec = FeatureSpec::table3(ShapeKind::Centerline);
        // 100 points on a bent cable; Table 3 fits 64, so they are resampled.
        let points: Vec<_> =
            (0..100).map(|i| nalgebra::Point3::new(0.004 * i as f64, 0.02 * (0.05 * i as f64).sin(), 0.8)).collect();
        let target = TargetFile::from_points(&spec, &points, Some(0.01)).unwrap();
        assert_eq!(target.feature_spec.hash, spec.spec_hash());
        assert_eq!(target.features.len(), spec.feature_dim());
        assert_eq!(target.points.len(), spec.num_points());
        let message = target.to_message(3, &NodeId::new("operator-cli").unwrap()).unwrap();
        assert_eq!(message.features, target.features);
        // Too few points for a curve, or a surface with the wrong count, is an error.
        assert!(TargetFile::from_points(&spec, &points[..1], None).is_err());
        assert!(TargetFile::from_points(&FeatureSpec::table3(ShapeKind::Surface), &points, None).is_err());
    }
}
