//! Seeded analytic test shapes with noise: cables, closed contours and sheets, for tests,
//! benchmarks and the Fig. 16 study when no simulator or recording is at hand.

use crate::error::FitError;
use crate::resample::resample_polyline;
use crate::spec::NormBox;
use nalgebra::{Point3, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use std::f64::consts::PI;

/// Points of the dense curve each analytic shape is drawn from before resampling.
const DENSE: usize = 512;

/// The x, y box the sheets of [`sheets`] lie in (a 0.30 m × 0.20 m sheet centred at the
/// origin, with 1 cm of margin for in-plane motion).
pub const SHEET_BOX: NormBox = NormBox { x_min: -0.16, x_max: 0.16, y_min: -0.11, y_max: 0.11 };

fn noise(sigma_m: f64) -> Result<Normal<f64>, FitError> {
    if !(sigma_m.is_finite() && sigma_m >= 0.0) {
        return Err(FitError::InvalidArgument(format!("noise sigma must be finite and ≥ 0, got {sigma_m}")));
    }
    Normal::new(0.0, sigma_m)
        .map_err(|e| FitError::InvalidArgument(format!("noise sigma {sigma_m}: {e}")))
}

fn jitter<R: Rng>(p: &mut Point3<f64>, n: &Normal<f64>, rng: &mut R) {
    p.x += n.sample(rng);
    p.y += n.sample(rng);
    p.z += n.sample(rng);
}

/// `count` cables of about 0.5 m, each N ordered points equidistant in arc length, bent by
/// three random harmonics in each direction, with Gaussian noise of `noise_m` per
/// coordinate.
pub fn cables(count: usize, n_points: usize, noise_m: f64, seed: u64) -> Result<Vec<Vec<Point3<f64>>>, FitError> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let n = noise(noise_m)?;
    (0..count)
        .map(|_| {
            let mut amp = [[0.0; 3]; 3];
            let mut phase = [[0.0; 3]; 3];
            for axis in 0..3 {
                for k in 0..3 {
                    amp[axis][k] = rng.random_range(-0.06..0.06) / (k + 1) as f64;
                    phase[axis][k] = rng.random_range(0.0..2.0 * PI);
                }
            }
            let dense: Vec<Point3<f64>> = (0..DENSE)
                .map(|i| {
                    let t = i as f64 / (DENSE - 1) as f64;
                    let h = |axis: usize| -> f64 {
                        (0..3).map(|k| amp[axis][k] * ((k + 1) as f64 * PI * t + phase[axis][k]).sin()).sum()
                    };
                    Point3::new(0.45 * t + h(0), 0.05 + h(1), 0.6 + h(2))
                })
                .collect();
            let mut pts = resample_polyline(&dense, n_points, false)?;
            for p in &mut pts {
                jitter(p, &n, &mut rng);
            }
            Ok(pts)
        })
        .collect()
}

/// `count` closed loops of radius about 0.1 m in a tilted plane, radially perturbed by
/// harmonics 2–4 and rippled out of plane, N points equidistant around the loop with the
/// last point closing onto the first, plus noise (the closing point shares the first's).
pub fn contours(count: usize, n_points: usize, noise_m: f64, seed: u64) -> Result<Vec<Vec<Point3<f64>>>, FitError> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let n = noise(noise_m)?;
    (0..count)
        .map(|_| {
            let tilt: f64 = rng.random_range(-0.4..0.4);
            let e1 = Vector3::new(1.0, 0.0, 0.0);
            let e2 = Vector3::new(0.0, tilt.cos(), tilt.sin());
            let e3 = e1.cross(&e2);
            let start = rng.random_range(0.0..2.0 * PI);
            let a: Vec<(f64, f64)> = (2..=4)
                .map(|k| (rng.random_range(-0.15..0.15) / (k as f64 - 1.0), rng.random_range(0.0..2.0 * PI)))
                .collect();
            let ripple = rng.random_range(-0.02..0.02);
            let centre = Vector3::new(0.0, 0.0, 0.6);
            let dense: Vec<Point3<f64>> = (0..DENSE)
                .map(|i| {
                    let th = start + 2.0 * PI * i as f64 / DENSE as f64;
                    let r = 0.1
                        * (1.0 + a.iter().enumerate().map(|(k, (ak, pk))| ak * ((k + 2) as f64 * th + pk).cos()).sum::<f64>());
                    Point3::from(centre + e1 * (r * th.cos()) + e2 * (r * th.sin()) + e3 * (ripple * (2.0 * th).sin()))
                })
                .collect();
            let mut pts = resample_polyline(&dense, n_points, true)?;
            let last = pts.len() - 1;
            for p in &mut pts[..last] {
                jitter(p, &n, &mut rng);
            }
            pts[last] = pts[0];
            Ok(pts)
        })
        .collect()
}

/// The grid (columns × rows) used for an N-point sheet: the factor pair of N closest to the
/// sheet's 3:2 aspect.
pub fn sheet_grid(n_points: usize) -> (usize, usize) {
    let mut best = (n_points, 1);
    let mut best_cost = f64::INFINITY;
    for rows in 1..=n_points {
        if n_points.is_multiple_of(rows) {
            let cols = n_points / rows;
            let cost = ((cols as f64 / rows as f64).ln() - 1.5f64.ln()).abs();
            if cost < best_cost {
                best_cost = cost;
                best = (cols, rows);
            }
        }
    }
    best
}

/// `count` sheets of 0.30 m × 0.20 m inside [`SHEET_BOX`], sampled on a grid of N points
/// ordered row by row, bent (quadratic and twist terms) with a Gaussian bump, moved in-plane
/// by up to 5 mm (and each point by up to 3 mm), with noise of `noise_m` on every coordinate.
pub fn sheets(count: usize, n_points: usize, noise_m: f64, seed: u64) -> Result<Vec<Vec<Point3<f64>>>, FitError> {
    if n_points < 4 {
        return Err(FitError::InvalidArgument(format!("a sheet needs at least 4 points, got {n_points}")));
    }
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let n = noise(noise_m)?;
    let (cols, rows) = sheet_grid(n_points);
    (0..count)
        .map(|_| {
            let bend_x = rng.random_range(-0.08..0.08);
            let bend_y = rng.random_range(-0.08..0.08);
            let twist = rng.random_range(-0.5..0.5);
            let bump = rng.random_range(-0.03..0.03);
            let (bx, by) = (rng.random_range(-0.1..0.1), rng.random_range(-0.06..0.06));
            let width = rng.random_range(0.04..0.08);
            let shift = (rng.random_range(-0.005..0.005), rng.random_range(-0.005..0.005));
            let mut pts = Vec::with_capacity(n_points);
            for r in 0..rows {
                for c in 0..cols {
                    // Per-point in-plane slack: a deforming sheet's sorted pixels are not a
                    // perfect grid, and rows of exactly equal y would cap the y order.
                    let x = -0.15 + 0.30 * c as f64 / (cols - 1).max(1) as f64 + shift.0 + rng.random_range(-0.003..0.003);
                    let y = -0.10 + 0.20 * r as f64 / (rows - 1).max(1) as f64 + shift.1 + rng.random_range(-0.003..0.003);
                    let g = ((x - bx).powi(2) + (y - by).powi(2)) / (2.0 * width * width);
                    let z = 0.6 + bend_x * x * x / 0.0225 * 0.1 + bend_y * y * y / 0.01 * 0.1 + twist * x * y + bump * (-g).exp();
                    let mut p = Point3::new(x, y, z);
                    jitter(&mut p, &n, &mut rng);
                    pts.push(p);
                }
            }
            Ok(pts)
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn seeded_and_sized() {
        let a = cables(3, 64, 0.001, 7).unwrap();
        let b = cables(3, 64, 0.001, 7).unwrap();
        assert_eq!(a, b);
        assert_ne!(a, cables(3, 64, 0.001, 8).unwrap());
        assert!(a.iter().all(|c| c.len() == 64));
        let c = contours(2, 64, 0.001, 1).unwrap();
        assert!(c.iter().all(|c| c.len() == 64 && c[0] == c[63]));
        let s = sheets(2, 32, 0.001, 1).unwrap();
        assert_eq!(sheet_grid(32), (8, 4));
        for p in s.iter().flatten() {
            let (u, v) = SHEET_BOX.normalise(p.x, p.y);
            assert!((-0.01..=1.01).contains(&u) && (-0.01..=1.01).contains(&v));
        }
        assert!(cables(1, 64, -1.0, 0).is_err());
    }
}
