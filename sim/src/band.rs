//! Symmetric positive-definite banded matrices and their Cholesky factor.
//!
//! Row `i` stores columns `i − bw ..= i` contiguously, so the inner products of
//! the factorisation and the substitutions run over contiguous slices.

use crate::error::SimError;

/// Lower band of a symmetric matrix, `n × n` with half-bandwidth `bw`.
#[derive(Clone, Debug)]
pub(crate) struct BandMatrix {
    n: usize,
    bw: usize,
    data: Vec<f64>,
}

impl BandMatrix {
    pub(crate) fn zeros(n: usize, bw: usize) -> Self {
        BandMatrix {
            n,
            bw,
            data: vec![0.0; n * (bw + 1)],
        }
    }

    #[inline]
    fn index(&self, i: usize, j: usize) -> usize {
        // Callers guarantee j <= i <= j + bw.
        i * (self.bw + 1) + (j + self.bw - i)
    }

    /// Adds `value` at `(i, j)`; entries above the diagonal are mirrored to the lower band.
    #[inline]
    pub(crate) fn add(&mut self, i: usize, j: usize, value: f64) {
        let (r, c) = if i >= j { (i, j) } else { (j, i) };
        debug_assert!(r - c <= self.bw);
        let k = self.index(r, c);
        self.data[k] += value;
    }

    pub(crate) fn max_diagonal(&self) -> f64 {
        (0..self.n)
            .map(|i| self.data[self.index(i, i)])
            .fold(0.0, f64::max)
    }

    pub(crate) fn add_to_diagonal(&mut self, value: f64) {
        for i in 0..self.n {
            let k = self.index(i, i);
            self.data[k] += value;
        }
    }

    /// Work of one factorisation, in multiply-adds (≈ n·bw²/2).
    pub(crate) fn factor_work(n: usize, bw: usize) -> f64 {
        n as f64 * (bw as f64) * (bw as f64) * 0.5
    }

    /// In-place Cholesky `A = L·Lᵀ`. Fails on a non-positive pivot.
    pub(crate) fn into_cholesky(mut self) -> Result<BandCholesky, (SimError, BandMatrix)> {
        let n = self.n;
        let bw = self.bw;
        let w = bw + 1;
        for i in 0..n {
            let k0 = i.saturating_sub(bw);
            for j in k0..=i {
                let len = j - k0;
                let row_i = i * w + (k0 + bw - i);
                let row_j = j * w + (k0 + bw - j);
                let dot = dot(&self.data[row_i..row_i + len], &self.data[row_j..row_j + len]);
                let idx = i * w + (j + bw - i);
                let s = self.data[idx] - dot;
                if i == j {
                    if s.is_nan() || s <= 0.0 || s.is_infinite() {
                        return Err((SimError::Factorization { pivot: i }, self));
                    }
                    self.data[idx] = s.sqrt();
                } else {
                    let djj = self.data[j * w + bw];
                    self.data[idx] = s / djj;
                }
            }
        }
        Ok(BandCholesky { l: self })
    }
}

/// Cholesky factor of a [`BandMatrix`].
#[derive(Clone, Debug)]
pub(crate) struct BandCholesky {
    l: BandMatrix,
}

impl BandCholesky {
    pub(crate) fn dim(&self) -> usize {
        self.l.n
    }

    /// Solves `A·x = b` in place (`b` becomes `x`).
    pub(crate) fn solve_in_place(&self, b: &mut [f64]) {
        let n = self.l.n;
        let bw = self.l.bw;
        let w = bw + 1;
        let data = &self.l.data;
        // Forward: L·y = b.
        for i in 0..n {
            let k0 = i.saturating_sub(bw);
            let row = i * w + (k0 + bw - i);
            let s = dot(&data[row..row + (i - k0)], &b[k0..i]);
            b[i] = (b[i] - s) / data[i * w + bw];
        }
        // Backward: Lᵀ·x = y, as column updates over contiguous rows of L.
        for i in (0..n).rev() {
            let xi = b[i] / data[i * w + bw];
            b[i] = xi;
            let k0 = i.saturating_sub(bw);
            let row = i * w + (k0 + bw - i);
            for (bk, lik) in b[k0..i].iter_mut().zip(&data[row..row + (i - k0)]) {
                *bk -= lik * xi;
            }
        }
    }
}

/// Dot product with four independent accumulators so that it vectorises.
#[inline]
fn dot(a: &[f64], b: &[f64]) -> f64 {
    let mut acc = [0.0f64; 4];
    let chunks_a = a.chunks_exact(4);
    let chunks_b = b.chunks_exact(4);
    let rem_a = chunks_a.remainder();
    let rem_b = chunks_b.remainder();
    for (ca, cb) in chunks_a.zip(chunks_b) {
        acc[0] += ca[0] * cb[0];
        acc[1] += ca[1] * cb[1];
        acc[2] += ca[2] * cb[2];
        acc[3] += ca[3] * cb[3];
    }
    let mut s = (acc[0] + acc[2]) + (acc[1] + acc[3]);
    for (x, y) in rem_a.iter().zip(rem_b) {
        s += x * y;
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    #[allow(clippy::needless_range_loop)]
    fn solves_a_banded_spd_system() {
        let n = 40;
        let bw = 5;
        let mut a = BandMatrix::zeros(n, bw);
        let mut dense = vec![vec![0.0; n]; n];
        for i in 0..n {
            for j in i.saturating_sub(bw)..=i {
                let v = if i == j { 20.0 + i as f64 * 0.1 } else { 1.0 / (1.0 + (i + 2 * j) as f64 % 7.0) };
                a.add(i, j, v);
                dense[i][j] = v;
                dense[j][i] = v;
            }
        }
        let x_true: Vec<f64> = (0..n).map(|i| (i as f64 * 0.37).sin()).collect();
        let mut b: Vec<f64> = (0..n)
            .map(|i| (0..n).map(|j| dense[i][j] * x_true[j]).sum())
            .collect();
        let chol = match a.into_cholesky() {
            Ok(c) => c,
            Err((e, _)) => panic!("factorisation failed: {e}"),
        };
        chol.solve_in_place(&mut b);
        for (x, t) in b.iter().zip(&x_true) {
            assert!((x - t).abs() < 1e-12, "{x} vs {t}");
        }
    }

    #[test]
    fn rejects_an_indefinite_matrix() {
        let mut a = BandMatrix::zeros(3, 1);
        a.add(0, 0, 1.0);
        a.add(1, 0, 2.0);
        a.add(1, 1, 1.0);
        a.add(2, 2, 1.0);
        assert!(matches!(a.into_cholesky(), Err((SimError::Factorization { pivot: 1 }, _))));
    }
}
