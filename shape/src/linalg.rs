//! Small dense kernels for the per-frame hot path, on caller-owned buffers (no allocation).

use crate::error::FitError;

/// Index of (i, j), j ≤ i, in a row-wise packed lower triangle.
#[inline]
pub(crate) fn packed(i: usize, j: usize) -> usize {
    i * (i + 1) / 2 + j
}

/// Pivots below this fraction of the largest diagonal entry mean the normal matrix is
/// numerically singular (its condition number passes ~1e12).
const PIVOT_TOL: f64 = 1e-12;

/// Solves G x = b in place for a symmetric positive definite G (packed lower, q×q),
/// overwriting G with its Cholesky factor L (with 1/l_jj stored on the diagonal) and b
/// with x.
pub(crate) fn cholesky_solve_packed(
    g: &mut [f64],
    q: usize,
    b: &mut [f64],
    context: &'static str,
) -> Result<(), FitError> {
    let max_diag = (0..q).map(|i| g[packed(i, i)]).fold(0.0f64, f64::max);
    if !max_diag.is_finite() || max_diag <= 0.0 {
        return Err(FitError::Singular { context });
    }
    for j in 0..q {
        let mut d = g[packed(j, j)];
        for k in 0..j {
            d -= g[packed(j, k)] * g[packed(j, k)];
        }
        // NaN fails this test too.
        if d.is_nan() || d <= PIVOT_TOL * max_diag {
            return Err(FitError::Singular { context });
        }
        let inv = 1.0 / d.sqrt();
        g[packed(j, j)] = inv;
        let row_j = packed(j, 0);
        for i in (j + 1)..q {
            let row_i = packed(i, 0);
            let mut s = g[row_i + j];
            for k in 0..j {
                s -= g[row_i + k] * g[row_j + k];
            }
            g[row_i + j] = s * inv;
        }
    }
    // The diagonal holds 1/l_jj from here on: substitution multiplies instead of dividing,
    // which shortens its dependency chain (a divide costs several multiplies' latency).
    // L y = b
    for i in 0..q {
        let row_i = packed(i, 0);
        let mut s = b[i];
        for k in 0..i {
            s -= g[row_i + k] * b[k];
        }
        b[i] = s * g[row_i + i];
    }
    // Lᵀ x = y
    for i in (0..q).rev() {
        let mut s = b[i];
        for k in (i + 1)..q {
            s -= g[packed(k, i)] * b[k];
        }
        b[i] = s * g[packed(i, i)];
    }
    Ok(())
}

/// Two independent [`cholesky_solve_packed`] problems of the same size, interleaved in one
/// loop so that the CPU overlaps their dependency chains (each alone is latency-bound:
/// every pivot waits on a square root). On failure, says which one (0 or 1) failed; the
/// buffers are then unspecified.
pub(crate) fn cholesky_solve_packed_pair(
    g: [&mut [f64]; 2],
    q: usize,
    b: [&mut [f64]; 2],
) -> Result<(), usize> {
    let [g0, g1] = g;
    let [b0, b1] = b;
    let max0 = (0..q).map(|i| g0[packed(i, i)]).fold(0.0f64, f64::max);
    let max1 = (0..q).map(|i| g1[packed(i, i)]).fold(0.0f64, f64::max);
    if !max0.is_finite() || max0 <= 0.0 {
        return Err(0);
    }
    if !max1.is_finite() || max1 <= 0.0 {
        return Err(1);
    }
    for j in 0..q {
        let row_j = packed(j, 0);
        let (mut d0, mut d1) = (g0[row_j + j], g1[row_j + j]);
        for k in 0..j {
            d0 -= g0[row_j + k] * g0[row_j + k];
            d1 -= g1[row_j + k] * g1[row_j + k];
        }
        if d0.is_nan() || d0 <= PIVOT_TOL * max0 {
            return Err(0);
        }
        if d1.is_nan() || d1 <= PIVOT_TOL * max1 {
            return Err(1);
        }
        let (inv0, inv1) = (1.0 / d0.sqrt(), 1.0 / d1.sqrt());
        g0[row_j + j] = inv0;
        g1[row_j + j] = inv1;
        for i in (j + 1)..q {
            let row_i = packed(i, 0);
            let (mut s0, mut s1) = (g0[row_i + j], g1[row_i + j]);
            for k in 0..j {
                s0 -= g0[row_i + k] * g0[row_j + k];
                s1 -= g1[row_i + k] * g1[row_j + k];
            }
            g0[row_i + j] = s0 * inv0;
            g1[row_i + j] = s1 * inv1;
        }
    }
    for i in 0..q {
        let row_i = packed(i, 0);
        let (mut s0, mut s1) = (b0[i], b1[i]);
        for k in 0..i {
            s0 -= g0[row_i + k] * b0[k];
            s1 -= g1[row_i + k] * b1[k];
        }
        b0[i] = s0 * g0[row_i + i];
        b1[i] = s1 * g1[row_i + i];
    }
    for i in (0..q).rev() {
        let (mut s0, mut s1) = (b0[i], b1[i]);
        for k in (i + 1)..q {
            let idx = packed(k, i);
            s0 -= g0[idx] * b0[k];
            s1 -= g1[idx] * b1[k];
        }
        let idx = packed(i, i);
        b0[i] = s0 * g0[idx];
        b1[i] = s1 * g1[idx];
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn solves_spd_system() {
        // G = [[4,2,0],[2,5,1],[0,1,3]], x = [1,-2,0.5]
        let mut g = vec![4.0, 2.0, 5.0, 0.0, 1.0, 3.0];
        let x = [1.0, -2.0, 0.5];
        let mut b = vec![4.0 * x[0] + 2.0 * x[1], 2.0 * x[0] + 5.0 * x[1] + x[2], x[1] + 3.0 * x[2]];
        cholesky_solve_packed(&mut g, 3, &mut b, "t").unwrap();
        for (a, e) in b.iter().zip(x) {
            assert!((a - e).abs() < 1e-12);
        }
    }

    #[test]
    fn pair_matches_single_and_reports_the_failing_one() {
        let g = vec![4.0, 2.0, 5.0, 0.0, 1.0, 3.0];
        let b = vec![1.0, 2.0, 3.0];
        let (mut g1, mut b1) = (g.clone(), b.clone());
        cholesky_solve_packed(&mut g1, 3, &mut b1, "t").unwrap();
        let (mut ga, mut gb) = (g.clone(), g.clone());
        let (mut ba, mut bb) = (b.clone(), vec![-1.0, 0.5, 2.0]);
        cholesky_solve_packed_pair([&mut ga, &mut gb], 3, [&mut ba, &mut bb]).unwrap();
        assert_eq!(ba, b1);
        let (mut g2, mut b2) = (g.clone(), vec![-1.0, 0.5, 2.0]);
        cholesky_solve_packed(&mut g2, 3, &mut b2, "t").unwrap();
        assert_eq!(bb, b2);
        let mut singular = vec![1.0, 1.0, 1.0];
        let mut ok = vec![2.0, 0.0, 2.0];
        assert_eq!(
            cholesky_solve_packed_pair([&mut ok, &mut singular], 2, [&mut [1.0, 1.0], &mut [1.0, 1.0]]),
            Err(1)
        );
    }

    #[test]
    fn rejects_singular_and_nan() {
        let mut g = vec![1.0, 1.0, 1.0];
        assert!(cholesky_solve_packed(&mut g, 2, &mut [1.0, 1.0], "t").is_err());
        let mut g = vec![f64::NAN, 0.0, 1.0];
        assert!(cholesky_solve_packed(&mut g, 2, &mut [1.0, 1.0], "t").is_err());
        let mut g = vec![0.0, 0.0, 0.0];
        assert!(cholesky_solve_packed(&mut g, 2, &mut [1.0, 1.0], "t").is_err());
    }
}
