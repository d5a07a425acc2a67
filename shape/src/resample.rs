//! Equidistant arc-length resampling and farthest point sampling.

use crate::error::FitError;
use nalgebra::Point3;

/// Resamples an ordered polyline to `count` points equally spaced in arc length, the first
/// at the polyline's start and the last at its end, so that ρ_i = (i-1)/(N-1) of §III-A is
/// exact. With `closed`, the closing segment (last → first) is part of the path and the
/// last sample lands back on the first point.
///
/// Repeated points (zero-length segments) are skipped. Errors: fewer than 2 points or
/// samples, a non-finite point, or zero total length.
pub fn resample_polyline(points: &[Point3<f64>], count: usize, closed: bool) -> Result<Vec<Point3<f64>>, FitError> {
    let mut out = vec![Point3::origin(); count];
    resample_polyline_into(points, closed, &mut out)?;
    Ok(out)
}

/// [`resample_polyline`] into a caller's buffer (its length is the sample count); does not
/// allocate.
pub fn resample_polyline_into(points: &[Point3<f64>], closed: bool, out: &mut [Point3<f64>]) -> Result<(), FitError> {
    if points.len() < 2 {
        return Err(FitError::InvalidArgument(format!("a polyline needs at least 2 points, got {}", points.len())));
    }
    if out.len() < 2 {
        return Err(FitError::InvalidArgument(format!("resampling needs at least 2 samples, got {}", out.len())));
    }
    if let Some(index) = points.iter().position(|p| !(p.x.is_finite() && p.y.is_finite() && p.z.is_finite())) {
        return Err(FitError::NonFiniteInput { index });
    }
    let segments = if closed { points.len() } else { points.len() - 1 };
    let seg = |i: usize| (points[i], points[(i + 1) % points.len()]);
    let total: f64 = (0..segments).map(|i| {
        let (a, b) = seg(i);
        (b - a).norm()
    }).sum();
    if !total.is_finite() || total <= 0.0 {
        return Err(FitError::DegeneratePolyline);
    }
    let last = out.len() - 1;
    let step = total / last as f64;
    let mut i = 0;
    let mut start_len = 0.0;
    let (mut a, mut b) = seg(0);
    let mut len = (b - a).norm();
    for (k, o) in out.iter_mut().enumerate() {
        if k == last {
            *o = if closed { points[0] } else { points[points.len() - 1] };
            break;
        }
        let target = k as f64 * step;
        while start_len + len < target && i + 1 < segments {
            start_len += len;
            i += 1;
            (a, b) = seg(i);
            len = (b - a).norm();
        }
        let t = if len > 0.0 { ((target - start_len) / len).clamp(0.0, 1.0) } else { 0.0 };
        *o = a + (b - a) * t;
    }
    Ok(())
}

/// Farthest point sampling (§IV-A): `count` indices into `points`, starting from index 0 and
/// each next one the point farthest from those already chosen (ties go to the lower index).
/// Returned in selection order; sort them to keep the shape's ordering.
pub fn farthest_point_sampling(points: &[Point3<f64>], count: usize) -> Result<Vec<usize>, FitError> {
    if count == 0 || count > points.len() {
        return Err(FitError::InvalidArgument(format!(
            "cannot sample {count} of {} points",
            points.len()
        )));
    }
    if let Some(index) = points.iter().position(|p| !(p.x.is_finite() && p.y.is_finite() && p.z.is_finite())) {
        return Err(FitError::NonFiniteInput { index });
    }
    let mut chosen = Vec::with_capacity(count);
    let mut nearest = vec![f64::INFINITY; points.len()];
    let mut current = 0;
    chosen.push(current);
    while chosen.len() < count {
        // A chosen point never wins again, even among duplicates at distance 0.
        nearest[current] = f64::NEG_INFINITY;
        let c = points[current];
        let mut best = (f64::NEG_INFINITY, 0);
        for (i, (p, d)) in points.iter().zip(nearest.iter_mut()).enumerate() {
            let dist = (p - c).norm_squared();
            if dist < *d {
                *d = dist;
            }
            if *d > best.0 {
                best = (*d, i);
            }
        }
        current = best.1;
        chosen.push(current);
    }
    Ok(chosen)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn resample_straight_line_is_equidistant() {
        let pts = vec![Point3::new(0.0, 0.0, 0.0), Point3::new(0.25, 0.0, 0.0), Point3::new(0.25, 0.0, 0.0), Point3::new(1.0, 0.0, 0.0)];
        let out = resample_polyline(&pts, 5, false).unwrap();
        for (k, p) in out.iter().enumerate() {
            assert!((p.x - k as f64 * 0.25).abs() < 1e-12, "{p:?}");
        }
    }

    #[test]
    fn resample_closed_square() {
        let sq = vec![Point3::new(0.0, 0.0, 0.0), Point3::new(1.0, 0.0, 0.0), Point3::new(1.0, 1.0, 0.0), Point3::new(0.0, 1.0, 0.0)];
        let out = resample_polyline(&sq, 9, true).unwrap();
        assert_eq!(out[8], sq[0]);
        assert!((out[2] - sq[1]).norm() < 1e-12);
        assert!((out[4] - sq[2]).norm() < 1e-12);
        assert!((out[1] - Point3::new(0.5, 0.0, 0.0)).norm() < 1e-12);
        for w in out.windows(2) {
            assert!(((w[1] - w[0]).norm() - 0.5).abs() < 1e-12);
        }
    }

    #[test]
    fn resample_errors() {
        let p = Point3::new(1.0, 2.0, 3.0);
        assert_eq!(resample_polyline(&[p, p, p], 4, false), Err(FitError::DegeneratePolyline));
        assert!(matches!(resample_polyline(&[p], 4, false), Err(FitError::InvalidArgument(_))));
        assert!(matches!(resample_polyline(&[p, Point3::new(0.0, 0.0, 0.0)], 1, false), Err(FitError::InvalidArgument(_))));
        let bad = Point3::new(f64::NAN, 0.0, 0.0);
        assert_eq!(resample_polyline(&[p, bad], 4, false), Err(FitError::NonFiniteInput { index: 1 }));
    }

    #[test]
    fn fps_picks_extremes_and_is_deterministic() {
        let pts: Vec<_> = (0..11).map(|i| Point3::new(i as f64, 0.0, 0.0)).collect();
        let idx = farthest_point_sampling(&pts, 3).unwrap();
        assert_eq!(idx, vec![0, 10, 5]);
        assert_eq!(farthest_point_sampling(&pts, 11).unwrap().len(), 11);
        let all = farthest_point_sampling(&pts, 11).unwrap();
        let mut sorted = all.clone();
        sorted.sort_unstable();
        sorted.dedup();
        assert_eq!(sorted.len(), 11, "no index twice");
        assert!(farthest_point_sampling(&pts, 0).is_err());
        let same = vec![Point3::new(1.0, 1.0, 1.0); 4];
        let mut dup = farthest_point_sampling(&same, 4).unwrap();
        dup.sort_unstable();
        assert_eq!(dup, vec![0, 1, 2, 3], "duplicates are still distinct picks");
        assert!(farthest_point_sampling(&pts, 12).is_err());
    }
}
