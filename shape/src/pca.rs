//! PCA bases for reducing Π ∈ R^{rows×N} to Π̃ = Π V ∈ R^{rows×m} (§III-B).

use crate::error::FitError;
use crate::spec::PcaBasis;
use nalgebra::DMatrix;
use std::f64::consts::PI;

/// V = I_N: keeps Π whole (features before PCA).
pub fn identity(n: usize) -> PcaBasis {
    let mut values = vec![0.0; n * n];
    for k in 0..n {
        values[k * n + k] = 1.0;
    }
    PcaBasis { rows: n, cols: n, values }
}

/// The first m orthonormal DCT-II vectors of length N, the default when no basis has been
/// fitted. Column 0 is the constant 1/√N, so with m = 1 the feature is the mean of ϑ(ρ)
/// over the nodes (scaled by √N). DCT vectors are the limit of PCA for smooth, stationary
/// signals along the nodes, and need no data; fit a real basis with
/// [`crate::FeatureSpec::with_pca_from`] where calibration shapes exist.
pub fn dct(n: usize, m: usize) -> PcaBasis {
    let mut values = vec![0.0; n * m];
    for c in 0..m {
        let scale = if c == 0 { (1.0 / n as f64).sqrt() } else { (2.0 / n as f64).sqrt() };
        for k in 0..n {
            values[c * n + k] = scale * (PI * c as f64 * (k as f64 + 0.5) / n as f64).cos();
        }
    }
    PcaBasis { rows: n, cols: m, values }
}

/// The m leading eigenvectors of a symmetric positive semi-definite N×N matrix (Σ ΠᵀΠ), with
/// each column's sign fixed: its entries sum to a positive number, or where the sum is
/// negligible, its entry of largest magnitude is positive.
pub(crate) fn leading_eigenvectors(gram: DMatrix<f64>, m: usize) -> Result<PcaBasis, FitError> {
    let n = gram.nrows();
    if m == 0 || m > n {
        return Err(FitError::InvalidArgument(format!("cannot keep {m} of {n} PCA components")));
    }
    if gram.iter().any(|v| !v.is_finite()) {
        return Err(FitError::NonFiniteResult);
    }
    let eig = nalgebra::SymmetricEigen::new(gram);
    let mut order: Vec<usize> = (0..n).collect();
    order.sort_by(|&a, &b| eig.eigenvalues[b].total_cmp(&eig.eigenvalues[a]));
    let mut values = Vec::with_capacity(n * m);
    for &c in order.iter().take(m) {
        let col = eig.eigenvectors.column(c);
        let sum: f64 = col.iter().sum();
        let sign = if sum.abs() > 1e-9 {
            sum.signum()
        } else {
            let (_, big) = col.iter().fold((0.0f64, 1.0f64), |(best, s), &v| {
                if v.abs() > best { (v.abs(), v.signum()) } else { (best, s) }
            });
            big
        };
        values.extend(col.iter().map(|v| sign * v));
    }
    Ok(PcaBasis { rows: n, cols: m, values })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn dct_is_orthonormal_and_complete() {
        let v = dct(16, 16);
        for a in 0..16 {
            for b in 0..16 {
                let dot: f64 = (0..16).map(|k| v.get(k, a) * v.get(k, b)).sum();
                let want = if a == b { 1.0 } else { 0.0 };
                assert!((dot - want).abs() < 1e-12);
            }
        }
    }

    #[test]
    fn leading_eigenvectors_sorted_and_signed() {
        // diag(1, 5, 3) with a negative-leaning vector: leading is e1 (value 5).
        let g = DMatrix::from_diagonal(&nalgebra::DVector::from_vec(vec![1.0, 5.0, 3.0]));
        let v = leading_eigenvectors(g, 2).unwrap();
        assert!((v.get(1, 0) - 1.0).abs() < 1e-12);
        assert!((v.get(2, 1) - 1.0).abs() < 1e-12);
        assert!(leading_eigenvectors(DMatrix::zeros(3, 3), 4).is_err());
    }
}
