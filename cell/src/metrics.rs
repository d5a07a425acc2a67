//! The metrics of §VII-D and §VII-F, computed from a run's per-tick trace.
//!
//! - T_max: servo ticks from the start of servoing to the finish: the tick at which the
//!   planner stopped for good at the target (`Done`, or the start of a rest on filled
//!   shapes that seen ones then confirmed), or the tick budget. The ticks it then held
//!   still waiting for a view of the whole object are `waited_for_view`.
//! - t_d: servo ticks until the error first falls to 10 % of its first servo value.
//! - t_s: ticks from that moment until it first falls below the threshold.
//! - d_eff: distance the end effector travelled while servoing, m.
//! - Q3 (eq. 39): mean and maximum over the servo ticks that had a Ĵ.
//! - T1 and T2 (eq. 24): means over the ticks that report them.
//! - Workspace violations: servo ticks whose robot position lies outside the task box.
//! - Governed ticks: servo ticks on which the robot edge's governor changed the command.
//! - Occlusion compensation, over the occluded ticks: the fill error (mean distance of the
//!   fused hidden points from the same points in the clear view), the gap between the
//!   planner's error and the clear-view error, and at each exit of the occluder the jump
//!   of the planner's error; the last two as fractions of ‖s* − s_0‖.

use serde::{Deserialize, Serialize};

/// One servo tick of a run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TracePoint {
    /// Servo tick index (0 = first servo tick).
    pub tick: u64,
    /// ‖s* − s_k‖ with the features the planner used, if it had any.
    pub error: Option<f64>,
    /// ‖s* − s_k‖ on the true (unoccluded) shape.
    pub true_error: f64,
    /// Robot position r_k, m.
    pub r: [f64; 3],
    /// The planner's command u_k, m/s.
    pub u: [f64; 3],
    /// The velocity the robot edge's governor let through to the arm for u_k, m/s.
    #[serde(default)]
    pub applied: [f64; 3],
    pub q3: Option<f64>,
    pub t1: Option<f64>,
    pub t2: Option<f64>,
    /// Whether the planner held still in `Confirming` this tick: at rest under the
    /// threshold on filled shapes, waiting for seen ones.
    #[serde(default)]
    pub confirming: bool,
    /// Whether the occluder covered part of the object this tick.
    pub occluded: bool,
    /// Fraction of the object's points the camera saw.
    pub visible_fraction: f64,
    /// Whether a fallback shaped the command.
    pub fallback: bool,
    /// Mean distance, m, of the points the camera did not see (filled by the fusion) from
    /// the same points of the clear view: how far the fill is from the truth.
    #[serde(default)]
    pub fill_error_m: Option<f64>,
    /// On a frame with hidden points: the mean distance, m, of the points the camera saw
    /// from the same points of the clear view. They are the same pixels, so this is how
    /// far fusion moved them along the object (resampling around a filled stretch of
    /// another length).
    #[serde(default)]
    pub seen_shift_m: Option<f64>,
}

/// The fill error of one observation: the mean distance of its hidden points (`visible`
/// false) from the same points of the clear view, m. None when nothing is hidden or the
/// shapes differ in size.
pub fn fill_error(fused: &[[f64; 3]], visible: &[bool], clear: &[[f64; 3]]) -> Option<f64> {
    distance_where(fused, visible, clear, false)
}

/// The seen shift of one observation: the mean distance of its seen points from the same
/// points of the clear view, m. None when nothing is hidden (nothing was fused), or the
/// shapes differ in size.
pub fn seen_shift(fused: &[[f64; 3]], visible: &[bool], clear: &[[f64; 3]]) -> Option<f64> {
    if visible.iter().all(|v| *v) {
        return None;
    }
    distance_where(fused, visible, clear, true)
}

/// The mean distance of the points whose visibility is `seen` from the same points of `clear`.
fn distance_where(fused: &[[f64; 3]], visible: &[bool], clear: &[[f64; 3]], seen: bool) -> Option<f64> {
    if fused.len() != clear.len() || fused.len() != visible.len() {
        return None;
    }
    mean(
        fused
            .iter()
            .zip(clear)
            .zip(visible)
            .filter(|(_, v)| **v == seen)
            .map(|((a, b), _)| ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()),
    )
}

/// An axis-aligned box, m.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Box3 {
    pub min_m: [f64; 3],
    pub max_m: [f64; 3],
}

impl Box3 {
    /// Whether `r` lies outside by more than `tolerance_m` on some axis.
    pub fn violated_by(&self, r: &[f64; 3], tolerance_m: f64) -> bool {
        (0..3).any(|i| r[i] < self.min_m[i] - tolerance_m || r[i] > self.max_m[i] + tolerance_m)
    }
}

/// The metrics of one run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Metrics {
    pub converged: bool,
    pub t_max: u64,
    /// Ticks a converged run held still after T_max, at rest on filled shapes, until seen
    /// ones confirmed the task done.
    #[serde(default)]
    pub waited_for_view: u64,
    pub t_d: Option<u64>,
    pub t_s: Option<u64>,
    pub d_eff_m: f64,
    pub initial_error: f64,
    pub final_error: f64,
    pub threshold: f64,
    pub q3_mean: Option<f64>,
    pub q3_max: Option<f64>,
    pub t1_mean: Option<f64>,
    pub t2_mean: Option<f64>,
    pub workspace_violations: u64,
    /// Largest distance outside the task box, m.
    pub max_workspace_excess_m: f64,
    /// Largest |u| component the planner commanded, m/s.
    pub max_speed_mps: f64,
    /// Largest |u| component the governor let through, m/s.
    #[serde(default)]
    pub max_applied_speed_mps: f64,
    /// Servo ticks on which the governor changed the planner's command.
    #[serde(default)]
    pub governed_ticks: u64,
    pub occluded_ticks: u64,
    pub fallback_ticks: u64,
    /// Mean fill error over the occluded ticks with hidden points, m.
    #[serde(default)]
    pub fill_error_mean_m: Option<f64>,
    /// Mean seen shift over the occluded ticks with hidden points, m.
    #[serde(default)]
    pub seen_shift_mean_m: Option<f64>,
    /// Mean |planner's error − clear-view error| over the occluded ticks, as a fraction of
    /// ‖s* − s_0‖.
    #[serde(default)]
    pub occluded_error_gap: Option<f64>,
    /// Largest jump |e_k − e_{k−1}| of the planner's error at the first clear tick after an
    /// occluded one, as a fraction of ‖s* − s_0‖.
    #[serde(default)]
    pub exit_jump: Option<f64>,
}

/// Tolerance of the workspace check: the MPC's solver tolerance and the sim's substeps
/// leave positions a few micrometres past a bound the controller held.
pub const WORKSPACE_TOLERANCE_M: f64 = 1e-4;

/// A command differs from what the governor applied when some axis differs by more than
/// this, m/s (far below the 1e-3 m/s a clamp at the paper's limits would leave).
pub const GOVERNED_TOLERANCE_MPS: f64 = 1e-9;

/// Whether the governor changed command `u` into `applied` (m/s).
pub fn governed(u: &[f64; 3], applied: &[f64; 3]) -> bool {
    u.iter().zip(applied).any(|(a, b)| (a - b).abs() > GOVERNED_TOLERANCE_MPS)
}

/// t_d and t_s over the errors of the servo ticks, from the first one (a tick without
/// features has none): t_d, ticks until the error first falls to 10 % of its first value;
/// t_s, ticks from there until it first falls below `threshold`.
pub fn t_d_t_s(errors: &[Option<f64>], threshold: f64) -> (Option<u64>, Option<u64>) {
    let Some(first) = errors.iter().find_map(|e| *e) else { return (None, None) };
    let t_d = errors.iter().position(|e| e.is_some_and(|e| e <= 0.1 * first));
    let t_s = t_d.and_then(|d| errors[d..].iter().position(|e| e.is_some_and(|e| e < threshold)));
    (t_d.map(|d| d as u64), t_s.map(|s| s as u64))
}

fn mean(values: impl Iterator<Item = f64>) -> Option<f64> {
    let (sum, n) = values.fold((0.0, 0usize), |(s, n), v| (s + v, n + 1));
    (n > 0).then(|| sum / n as f64)
}

/// Computes the metrics of a trace. `converged` is whether the planner declared the task
/// done; `final_error` is measured on a clear view after the run. The errors used for
/// t_d and t_s are the planner's own (what it acts on), as in the paper's plots.
pub fn compute(trace: &[TracePoint], threshold: f64, converged: bool, final_error: f64, workspace: &Box3) -> Metrics {
    let errors: Vec<Option<f64>> = trace.iter().map(|t| t.error).collect();
    let initial_error = errors.iter().find_map(|e| *e).unwrap_or(f64::NAN);
    let (t_d, t_s) = t_d_t_s(&errors, threshold);
    let d_eff_m = trace
        .windows(2)
        .map(|w| {
            let (a, b) = (w[0].r, w[1].r);
            ((b[0] - a[0]).powi(2) + (b[1] - a[1]).powi(2) + (b[2] - a[2]).powi(2)).sqrt()
        })
        .sum();
    // A converged trace ends on its Done tick; the confirming ticks just before it were
    // spent at rest, waiting for the object to come into view.
    let waited_for_view = if converged {
        trace.iter().rev().skip(1).take_while(|t| t.confirming).count() as u64
    } else {
        0
    };
    let excess = |r: &[f64; 3]| -> f64 {
        (0..3).map(|i| (workspace.min_m[i] - r[i]).max(r[i] - workspace.max_m[i]).max(0.0)).fold(0.0, f64::max)
    };
    Metrics {
        converged,
        t_max: trace.len() as u64 - waited_for_view,
        waited_for_view,
        t_d,
        t_s,
        d_eff_m,
        initial_error,
        final_error,
        threshold,
        q3_mean: mean(trace.iter().filter_map(|t| t.q3)),
        q3_max: trace.iter().filter_map(|t| t.q3).reduce(f64::max),
        t1_mean: mean(trace.iter().filter_map(|t| t.t1)),
        t2_mean: mean(trace.iter().filter_map(|t| t.t2)),
        workspace_violations: trace.iter().filter(|t| workspace.violated_by(&t.r, WORKSPACE_TOLERANCE_M)).count() as u64,
        max_workspace_excess_m: trace.iter().map(|t| excess(&t.r)).fold(0.0, f64::max),
        max_speed_mps: trace.iter().flat_map(|t| t.u).map(f64::abs).fold(0.0, f64::max),
        max_applied_speed_mps: trace.iter().flat_map(|t| t.applied).map(f64::abs).fold(0.0, f64::max),
        governed_ticks: trace.iter().filter(|t| governed(&t.u, &t.applied)).count() as u64,
        occluded_ticks: trace.iter().filter(|t| t.occluded).count() as u64,
        fallback_ticks: trace.iter().filter(|t| t.fallback).count() as u64,
        fill_error_mean_m: mean(trace.iter().filter(|t| t.occluded).filter_map(|t| t.fill_error_m)),
        seen_shift_mean_m: mean(trace.iter().filter(|t| t.occluded).filter_map(|t| t.seen_shift_m)),
        occluded_error_gap: mean(
            trace.iter().filter(|t| t.occluded).filter_map(|t| t.error.map(|e| (e - t.true_error).abs() / initial_error)),
        )
        .filter(|g| g.is_finite()),
        exit_jump: trace
            .windows(2)
            .filter(|w| w[0].occluded && !w[1].occluded)
            .filter_map(|w| Some((w[1].error? - w[0].error?).abs() / initial_error))
            .filter(|j| j.is_finite())
            .reduce(f64::max),
    }
}

/// T1 and T2 of eq. (24) for one step: with ŝ_{k+1} = ŝ_k + Ĵ_k·Δr_k (the open-loop
/// prediction) and the measured s_{k+1}, T1 = ‖ŝ_{k+1} − s_{k+1}‖ and
/// T2 = ‖Δs_{k+1} − Ĵ_k·Δr_k‖.
pub fn t1_t2(s_hat_next: &[f64], s_next: &[f64], delta_s: &[f64], j_delta_r: &[f64]) -> (f64, f64) {
    let norm = |a: &[f64], b: &[f64]| a.iter().zip(b).map(|(x, y)| (x - y).powi(2)).sum::<f64>().sqrt();
    (norm(s_hat_next, s_next), norm(delta_s, j_delta_r))
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    fn point(tick: u64, error: f64, r: [f64; 3]) -> TracePoint {
        TracePoint {
            tick,
            error: Some(error),
            true_error: error,
            r,
            u: [0.0; 3],
            applied: [0.0; 3],
            q3: None,
            t1: None,
            t2: None,
            confirming: false,
            occluded: false,
            visible_fraction: 1.0,
            fallback: false,
            fill_error_m: None,
            seen_shift_m: None,
        }
    }

    /// A synthetic log whose metrics are worked out by hand:
    /// errors 1.0, 0.5, 0.2, 0.1, 0.05, 0.01, 0.004 with threshold 0.005;
    /// the robot moves 3-4-5 triangles: 5 mm per tick along (0.003, 0.004, 0).
    #[test]
    fn metrics_match_a_hand_computed_log() {
        let errors = [1.0, 0.5, 0.2, 0.1, 0.05, 0.01, 0.004];
        let mut trace: Vec<TracePoint> = errors
            .iter()
            .enumerate()
            .map(|(k, e)| point(k as u64, *e, [0.003 * k as f64, 0.004 * k as f64, 0.0]))
            .collect();
        trace[2].q3 = Some(2.0);
        trace[3].q3 = Some(4.0);
        trace[4].q3 = Some(3.0);
        trace[1].t1 = Some(0.1);
        trace[2].t1 = Some(0.3);
        trace[2].t2 = Some(0.02);
        trace[5].occluded = true;
        trace[5].fallback = true;
        trace[6].u = [0.0, -0.02, 0.004];
        trace[6].applied = [0.0, -0.01, 0.004];
        // The box ends at x = 0.013: ticks 5 (x = 0.015) and 6 (x = 0.018) are outside.
        let ws = Box3 { min_m: [-0.001, -0.001, -0.001], max_m: [0.013, 0.05, 0.001] };
        let m = compute(&trace, 0.005, true, 0.0045, &ws);
        assert_eq!(m.t_max, 7);
        // 10 % of 1.0 is first reached at tick 3 (0.1 ≤ 0.1).
        assert_eq!(m.t_d, Some(3));
        // From tick 3, the error first drops below 0.005 at tick 6: 3 ticks.
        assert_eq!(m.t_s, Some(3));
        assert!((m.d_eff_m - 6.0 * 0.005).abs() < 1e-12, "{}", m.d_eff_m);
        assert_eq!(m.q3_mean, Some(3.0));
        assert_eq!(m.q3_max, Some(4.0));
        assert!((m.t1_mean.unwrap() - 0.2).abs() < 1e-12);
        assert_eq!(m.t2_mean, Some(0.02));
        assert_eq!(m.workspace_violations, 2);
        assert!((m.max_workspace_excess_m - 0.005).abs() < 1e-12);
        assert_eq!(m.max_speed_mps, 0.02);
        assert_eq!(m.max_applied_speed_mps, 0.01);
        // Tick 6 was clamped; every other tick's command went through unchanged.
        assert_eq!(m.governed_ticks, 1);
        assert_eq!((m.occluded_ticks, m.fallback_ticks), (1, 1));
        assert_eq!((m.initial_error, m.final_error, m.converged), (1.0, 0.0045, true));
        // No fill measured; the occluder leaves at tick 6, where the error goes from 0.01
        // to 0.004.
        assert_eq!(m.fill_error_mean_m, None);
        assert!((m.exit_jump.unwrap() - 0.006).abs() < 1e-12, "{:?}", m.exit_jump);
        assert_eq!(m.occluded_error_gap, Some(0.0));
    }

    /// Two occlusions, worked out by hand, with ‖s* − s_0‖ = 2: the gaps |e − e_clear| of
    /// the occluded ticks are 0.2, 0.4 and 0.6 (mean 0.4, a fraction 0.2); the exits jump
    /// by |1.0 − 1.2| = 0.2 and |0.3 − 0.9| = 0.6 (the larger, 0.3 of the task).
    #[test]
    fn occlusion_metrics_match_a_hand_computed_log() {
        let rows = [(2.0, 2.0, false, None), (1.2, 1.0, true, Some(0.004)), (1.0, 1.0, false, None), (0.9, 0.5, true, Some(0.002)), (0.9, 0.3, true, None), (0.3, 0.3, false, None)];
        let trace: Vec<TracePoint> = rows
            .iter()
            .enumerate()
            .map(|(k, &(error, true_error, occluded, fill))| TracePoint {
                true_error,
                occluded,
                fill_error_m: fill,
                seen_shift_m: fill.map(|f| f / 2.0),
                ..point(k as u64, error, [0.0; 3])
            })
            .collect();
        let m = compute(&trace, 0.01, true, 0.3, &Box3 { min_m: [-1.0; 3], max_m: [1.0; 3] });
        assert!((m.fill_error_mean_m.unwrap() - 0.003).abs() < 1e-12);
        assert!((m.seen_shift_mean_m.unwrap() - 0.0015).abs() < 1e-12);
        assert!((m.occluded_error_gap.unwrap() - 0.2).abs() < 1e-12, "{:?}", m.occluded_error_gap);
        assert!((m.exit_jump.unwrap() - 0.3).abs() < 1e-12, "{:?}", m.exit_jump);
    }

    /// A run that came to rest on filled shapes at tick 3 and held still there for three
    /// ticks until seen ones confirmed it (Done at tick 6) finished at T_max = 4; the
    /// ticks it waited are counted apart. A run that did not converge keeps its length.
    #[test]
    fn t_max_ends_where_the_arm_stopped_for_good() {
        let mut trace: Vec<TracePoint> = (0..7).map(|k| point(k, 0.1 / (k + 1) as f64, [0.0; 3])).collect();
        // An earlier rest that a seen shape refuted (tick 1) does not count.
        for k in [1, 3, 4, 5] {
            trace[k].confirming = true;
        }
        let ws = Box3 { min_m: [-1.0; 3], max_m: [1.0; 3] };
        let m = compute(&trace, 0.005, true, 0.004, &ws);
        assert_eq!((m.t_max, m.waited_for_view), (4, 3));
        let m = compute(&trace, 0.005, false, 0.004, &ws);
        assert_eq!((m.t_max, m.waited_for_view), (7, 0));
    }

    #[test]
    fn the_fill_error_is_measured_on_the_hidden_points_only() {
        let clear = [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [2.0, 0.0, 0.0]];
        let fused = [[0.5, 0.0, 0.0], [1.0, 0.3, 0.0], [2.0, 0.0, 0.1]];
        let e = fill_error(&fused, &[true, false, false], &clear).unwrap();
        assert!((e - 0.2).abs() < 1e-12, "{e}");
        assert_eq!(fill_error(&fused, &[true; 3], &clear), None);
        assert_eq!(fill_error(&fused[..2], &[false; 2], &clear), None);
        // The seen point moved 0.5 along the object; with nothing hidden, no shift is taken.
        assert!((seen_shift(&fused, &[true, false, false], &clear).unwrap() - 0.5).abs() < 1e-12);
        assert_eq!(seen_shift(&fused, &[true; 3], &clear), None);
    }

    #[test]
    fn a_run_that_never_gets_close_has_no_t_d_or_t_s() {
        let trace: Vec<TracePoint> = [1.0, 0.9, 0.5, 0.3].iter().enumerate().map(|(k, e)| point(k as u64, *e, [0.0; 3])).collect();
        let ws = Box3 { min_m: [-1.0; 3], max_m: [1.0; 3] };
        let m = compute(&trace, 0.01, false, 0.3, &ws);
        assert_eq!((m.t_d, m.t_s, m.t_max), (None, None, 4));
        assert_eq!(m.d_eff_m, 0.0);
        assert_eq!((m.q3_mean, m.t1_mean, m.t2_mean), (None, None, None));
        assert_eq!(m.workspace_violations, 0);
    }

    #[test]
    fn t_s_waits_for_the_threshold_after_t_d() {
        // 10 % reached at tick 1; below 0.02 only at tick 4.
        let trace: Vec<TracePoint> =
            [1.0, 0.08, 0.05, 0.03, 0.019].iter().enumerate().map(|(k, e)| point(k as u64, *e, [0.0; 3])).collect();
        let m = compute(&trace, 0.02, true, 0.019, &Box3 { min_m: [-1.0; 3], max_m: [1.0; 3] });
        assert_eq!((m.t_d, m.t_s), (Some(1), Some(3)));
    }

    #[test]
    fn t1_and_t2_of_one_step_by_hand() {
        // ŝ = (1, 2), s = (1, 5): T1 = 3. Δs = (3, 4), ĴΔr = (0, 0): T2 = 5.
        let (t1, t2) = t1_t2(&[1.0, 2.0], &[1.0, 5.0], &[3.0, 4.0], &[0.0, 0.0]);
        assert_eq!((t1, t2), (3.0, 5.0));
    }
}
