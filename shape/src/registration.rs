//! Registration of a partially visible observation to a prior shape of N ordered points.
//!
//! The camera sees only part of the object; the prior (the predictor's ĉ_{k+1}, or the
//! last fused shape) has all N points. This aligns the prior to what is visible, decides
//! per prior point whether it has visible support, and fuses: visible points take observed
//! positions, hidden ones the aligned prior's. Steps:
//!
//! 1. Alignment (translation or rigid, ICP-style): each observed point is paired with the
//!    nearest point on the aligned prior's polyline (point-to-segment, so the prior's point
//!    spacing does not quantise the alignment; closed with `ObservedOrder::Closed`), pairs farther than 3× the gate are dropped as outliers,
//!    and the transform is re-estimated from the rest until it stops moving. Observed →
//!    prior is the right direction: every visible point has a counterpart on the object,
//!    but not every prior point has a visible one.
//! 2. Visibility: a prior point is visible when its nearest observed point lies within the
//!    gate.
//! 3. Ordering: when the observation is itself ordered along the object, the observed
//!    indices matched by consecutive visible prior points must run monotonically (cyclically
//!    for closed contours); the largest monotone subset is kept and the rest (matches that
//!    jumped to another part of the object, e.g. where a cable passes near itself) are
//!    marked hidden.
//! 4. Fusion: a visible point takes its projection onto the observed polyline (ordered) or
//!    its nearest observed point (unordered); a hidden point the aligned prior's position.

use crate::error::FitError;
use nalgebra::{Matrix3, Point3, Vector3};
use serde::{Deserialize, Serialize};

/// Segments searched either side of an observed point's previous match.
const LOCAL_SEARCH: usize = 4;

/// Which transform of the prior is fitted to the visible fragment before filling.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Alignment {
    /// Use the prior as it is.
    None,
    /// A translation only: robust with small fragments.
    Translation,
    /// Rotation and translation (Kabsch), falling back to translation when the matched
    /// points are too few or collinear.
    Rigid,
}

/// How the observed points are ordered.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ObservedOrder {
    /// A point set with no order: no monotonicity check, fusion snaps to nearest points.
    Unordered,
    /// Ordered along an open curve (a centreline fragment).
    Open,
    /// Ordered around a closed curve (a contour), starting anywhere.
    Closed,
}

/// Parameters of [`register_to_prior`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RegistrationParams {
    /// A prior point is visible if an observed point lies within this distance (metres)
    /// after alignment. About twice the point spacing is a good start.
    pub gate_m: f64,
    pub alignment: Alignment,
    pub observed_order: ObservedOrder,
    /// ICP iterations at most.
    pub max_iterations: usize,
    /// Fewer matched pairs than this and the prior is not moved.
    pub min_matches: usize,
}

impl Default for RegistrationParams {
    fn default() -> Self {
        RegistrationParams {
            gate_m: 0.01,
            alignment: Alignment::Translation,
            observed_order: ObservedOrder::Unordered,
            max_iterations: 50,
            min_matches: 3,
        }
    }
}

/// The fused shape and what was seen.
#[derive(Debug, Clone, PartialEq)]
pub struct Registration {
    /// N points: observed where visible, aligned prior elsewhere.
    pub fused: Vec<Point3<f64>>,
    /// Per prior point: had visible support.
    pub visible: Vec<bool>,
    /// The alignment applied to the prior: aligned = rotation · prior + translation.
    pub rotation: Matrix3<f64>,
    pub translation: Vector3<f64>,
    /// RMS distance of visible prior points to their observed counterparts (0 if none).
    pub rms_residual_m: f64,
}

impl Registration {
    /// Number of visible points.
    pub fn visible_count(&self) -> usize {
        self.visible.iter().filter(|v| **v).count()
    }
}

/// Registers the observed (partial) points to `prior` and fuses them; see the module docs.
/// An empty observation gives the prior unchanged, all hidden.
pub fn register_to_prior(
    observed: &[Point3<f64>],
    prior: &[Point3<f64>],
    params: &RegistrationParams,
) -> Result<Registration, FitError> {
    if prior.is_empty() {
        return Err(FitError::InvalidArgument("empty prior shape".into()));
    }
    if !(params.gate_m.is_finite() && params.gate_m > 0.0) {
        return Err(FitError::InvalidArgument(format!("gate must be finite and > 0, got {}", params.gate_m)));
    }
    let finite = |p: &Point3<f64>| p.x.is_finite() && p.y.is_finite() && p.z.is_finite();
    if prior.iter().any(|p| !finite(p)) {
        return Err(FitError::InvalidArgument("prior shape has non-finite points".into()));
    }
    if let Some(index) = observed.iter().position(|p| !finite(p)) {
        return Err(FitError::NonFiniteInput { index });
    }

    let closed = params.observed_order == ObservedOrder::Closed;
    let mut rotation = Matrix3::identity();
    let mut translation = Vector3::zeros();
    let mut aligned: Vec<Point3<f64>> = prior.to_vec();
    if !observed.is_empty() && params.alignment != Alignment::None {
        let outlier_gate = 3.0 * params.gate_m;
        let mut pairs: Vec<(Vector3<f64>, Vector3<f64>)> = Vec::with_capacity(observed.len());
        // Segment each observed point matched last time: after the first, global search,
        // the transform moves little, so only nearby segments are searched.
        let mut last_segment: Vec<Option<usize>> = vec![None; observed.len()];
        for _ in 0..params.max_iterations {
            pairs.clear();
            for (o, last) in observed.iter().zip(last_segment.iter_mut()) {
                let (seg, t, dist) = nearest_on_polyline(&aligned, o, closed, *last);
                *last = Some(seg);
                if dist <= outlier_gate {
                    let (a, b) = (prior[seg], prior[(seg + 1) % prior.len()]);
                    pairs.push(((a + (b - a) * t).coords, o.coords));
                }
            }
            if pairs.len() < params.min_matches.max(1) {
                break;
            }
            let (r, t) = estimate(&pairs, params.alignment);
            let moved = (t - translation).norm() + (r - rotation).norm() * params.gate_m;
            rotation = r;
            translation = t;
            for (a, p) in aligned.iter_mut().zip(prior) {
                *a = Point3::from(rotation * p.coords + translation);
            }
            // Sub-micrometre steps are far below depth noise.
            if moved < 1e-4 * params.gate_m {
                break;
            }
        }
    }

    let mut visible = vec![false; prior.len()];
    let mut matched = vec![0usize; prior.len()];
    if !observed.is_empty() {
        for (i, a) in aligned.iter().enumerate() {
            let (j, dist) = nearest(observed, a);
            matched[i] = j;
            visible[i] = dist <= params.gate_m;
        }
        // A closed prior may repeat its first point as its last (resample_polyline with
        // closed = true does): that point would break the cyclic order, so it follows point 0.
        let closing_duplicate = closed
            && prior.len() > 2
            && (prior[prior.len() - 1] - prior[0]).norm() <= 1e-9 * (1.0 + prior[0].coords.norm());
        let checked = if closing_duplicate { prior.len() - 1 } else { prior.len() };
        match params.observed_order {
            ObservedOrder::Unordered => {}
            ObservedOrder::Open => keep_monotone(&mut visible[..checked], &matched[..checked], observed.len(), false),
            ObservedOrder::Closed => keep_monotone(&mut visible[..checked], &matched[..checked], observed.len(), true),
        }
        if closing_duplicate {
            let last = prior.len() - 1;
            visible[last] = visible[0];
            matched[last] = matched[0];
        }
    }

    let mut fused = aligned.clone();
    let mut sq = 0.0;
    for i in 0..prior.len() {
        if !visible[i] {
            continue;
        }
        let j = matched[i];
        let target = match params.observed_order {
            ObservedOrder::Unordered => observed[j],
            ObservedOrder::Open | ObservedOrder::Closed => {
                project_on_neighbours(observed, j, &aligned[i], params.observed_order == ObservedOrder::Closed)
            }
        };
        sq += (target - aligned[i]).norm_squared();
        fused[i] = target;
    }
    let count = visible.iter().filter(|v| **v).count();
    let rms_residual_m = if count > 0 { (sq / count as f64).sqrt() } else { 0.0 };
    Ok(Registration { fused, visible, rotation, translation, rms_residual_m })
}

/// Index and distance of the point of `set` nearest to `p` (`set` non-empty).
fn nearest(set: &[Point3<f64>], p: &Point3<f64>) -> (usize, f64) {
    let mut best = (0, f64::INFINITY);
    for (i, q) in set.iter().enumerate() {
        let d = (q - p).norm_squared();
        if d < best.1 {
            best = (i, d);
        }
    }
    (best.0, best.1.sqrt())
}

/// The point of the polyline through `line` (closed: with the closing segment) nearest to
/// `p`, as (segment, parameter in [0, 1], distance).
/// With `near`, only the segments within [`LOCAL_SEARCH`] of it are searched.
fn nearest_on_polyline(line: &[Point3<f64>], p: &Point3<f64>, closed: bool, near: Option<usize>) -> (usize, f64, f64) {
    let n = line.len();
    if n == 1 {
        return (0, 0.0, (line[0] - p).norm());
    }
    let segments = if closed { n } else { n - 1 };
    let (from, count) = match near {
        Some(s) if 2 * LOCAL_SEARCH + 1 < segments => (s + segments - LOCAL_SEARCH, 2 * LOCAL_SEARCH + 1),
        _ => (0, segments),
    };
    let mut best = (0, 0.0, f64::INFINITY);
    for k in 0..count {
        // Wrapping at the ends of an open line only adds far candidates, which never win
        // unless they are nearer.
        let s = (from + k) % segments;
        let (a, b) = (line[s], line[(s + 1) % n]);
        let ab = b - a;
        let len2 = ab.norm_squared();
        let t = if len2 > 0.0 { ((p - a).dot(&ab) / len2).clamp(0.0, 1.0) } else { 0.0 };
        let d = (a + ab * t - p).norm_squared();
        if d < best.2 {
            best = (s, t, d);
        }
    }
    (best.0, best.1, best.2.sqrt())
}

/// Least-squares transform mapping the first of each pair onto the second.
fn estimate(pairs: &[(Vector3<f64>, Vector3<f64>)], alignment: Alignment) -> (Matrix3<f64>, Vector3<f64>) {
    let n = pairs.len() as f64;
    let cp = pairs.iter().map(|(p, _)| p).sum::<Vector3<f64>>() / n;
    let co = pairs.iter().map(|(_, o)| o).sum::<Vector3<f64>>() / n;
    if alignment == Alignment::Rigid && pairs.len() >= 3 {
        let mut h = Matrix3::zeros();
        for (p, o) in pairs {
            h += (p - cp) * (o - co).transpose();
        }
        let svd = h.svd(true, true);
        // Collinear or coincident matches leave the rotation undetermined: translate only.
        let well_posed = svd.singular_values[1] > 1e-9 * svd.singular_values[0].max(1e-300);
        if let (true, Some(u), Some(v_t)) = (well_posed, svd.u, svd.v_t) {
            let v = v_t.transpose();
            let det = (v * u.transpose()).determinant();
            let r = v * Matrix3::from_diagonal(&Vector3::new(1.0, 1.0, det.signum())) * u.transpose();
            return (r, co - r * cp);
        }
    }
    (Matrix3::identity(), co - cp)
}

/// Keeps the largest subset of visible points whose matched observed indices are monotone
/// along the prior (either direction; cyclic when `closed`).
fn keep_monotone(visible: &mut [bool], matched: &[usize], observed_len: usize, closed: bool) {
    let idx: Vec<usize> = (0..visible.len()).filter(|&i| visible[i]).collect();
    if idx.len() < 2 {
        return;
    }
    let seq: Vec<usize> = idx.iter().map(|&i| matched[i]).collect();
    let candidates: Vec<Vec<usize>> = if closed {
        // Unwrap relative to the first visible match, forward and backward.
        let s0 = seq[0];
        vec![
            seq.iter().map(|&j| (j + observed_len - s0) % observed_len).collect(),
            seq.iter().map(|&j| (s0 + observed_len - j) % observed_len).collect(),
        ]
    } else {
        vec![seq.clone(), seq.iter().map(|&j| observed_len - 1 - j).collect()]
    };
    let best = candidates
        .iter()
        .map(|c| longest_non_decreasing(c))
        .max_by_key(|keep| keep.iter().filter(|k| **k).count())
        .unwrap_or_default();
    for (&i, keep) in idx.iter().zip(best) {
        visible[i] = keep;
    }
}

/// Mask of one longest non-decreasing subsequence (patience sorting, O(n log n)).
fn longest_non_decreasing(seq: &[usize]) -> Vec<bool> {
    let mut tails: Vec<usize> = Vec::new(); // index into seq of the tail of each length
    let mut parent = vec![usize::MAX; seq.len()];
    for (i, &v) in seq.iter().enumerate() {
        let pos = tails.partition_point(|&t| seq[t] <= v);
        if pos > 0 {
            parent[i] = tails[pos - 1];
        }
        if pos == tails.len() {
            tails.push(i);
        } else {
            tails[pos] = i;
        }
    }
    let mut keep = vec![false; seq.len()];
    let mut cur = tails.last().copied().unwrap_or(usize::MAX);
    while cur != usize::MAX {
        keep[cur] = true;
        cur = parent[cur];
    }
    keep
}

/// The point nearest to `p` on the observed segments touching observed point `j`.
fn project_on_neighbours(observed: &[Point3<f64>], j: usize, p: &Point3<f64>, closed: bool) -> Point3<f64> {
    let n = observed.len();
    let mut best = observed[j];
    let mut best_d = (best - p).norm_squared();
    let mut consider = |a: Point3<f64>, b: Point3<f64>| {
        let ab = b - a;
        let len2 = ab.norm_squared();
        if len2 > 0.0 {
            let t = ((p - a).dot(&ab) / len2).clamp(0.0, 1.0);
            let q = a + ab * t;
            let d = (q - p).norm_squared();
            if d < best_d {
                best_d = d;
                best = q;
            }
        }
    };
    if j > 0 {
        consider(observed[j - 1], observed[j]);
    } else if closed && n > 1 {
        consider(observed[n - 1], observed[0]);
    }
    if j + 1 < n {
        consider(observed[j], observed[j + 1]);
    } else if closed && n > 1 {
        consider(observed[n - 1], observed[0]);
    }
    best
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lis_mask() {
        let keep = longest_non_decreasing(&[0, 1, 9, 2, 3, 4]);
        assert_eq!(keep, vec![true, true, false, true, true, true]);
        assert!(longest_non_decreasing(&[]).is_empty());
    }
}
