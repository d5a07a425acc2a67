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
    pub(crate) fn into_cholesky(self) -> Result<BandCholesky, (SimError, BandMatrix)> {
        if fused_kernels(self.bw) {
            #[cfg(target_arch = "x86_64")]
            // SAFETY: `fused_kernels` said the CPU has AVX2 and FMA.
            #[allow(unsafe_code)]
            return unsafe { self.factor_fma() };
        }
        self.factor::<false>()
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    fn factor_fma(self) -> Result<BandCholesky, (SimError, BandMatrix)> {
        self.factor::<true>()
    }

    #[inline(always)]
    fn factor<const FUSED: bool>(mut self) -> Result<BandCholesky, (SimError, BandMatrix)> {
        let n = self.n;
        let bw = self.bw;
        let w = bw + 1;
        for i in 0..n {
            let k0 = i.saturating_sub(bw);
            let mut j = k0;
            while j <= i {
                // With FUSED, four entries L[i, j..j+4] at once: their dot products share the
                // loads of row i over columns k0..j, and each then adds the products with
                // the entries of the block before it.
                if FUSED && j + 4 <= i {
                    let len = j - k0;
                    let row_i = i * w + (k0 + bw - i);
                    let rows: [usize; 4] = std::array::from_fn(|m| (j + m) * w + (k0 + bw - (j + m)));
                    let d = dot4(
                        &self.data[row_i..row_i + len],
                        std::array::from_fn(|m| &self.data[rows[m]..rows[m] + len]),
                    );
                    for (m, dm) in d.iter().enumerate() {
                        let col = j + m;
                        let mut s = self.data[i * w + (col + bw - i)] - dm;
                        for t in 0..m {
                            s -= self.data[i * w + (j + t + bw - i)] * self.data[col * w + (j + t + bw - col)];
                        }
                        self.data[i * w + (col + bw - i)] = s / self.data[col * w + bw];
                    }
                    j += 4;
                    continue;
                }
                let len = j - k0;
                let row_i = i * w + (k0 + bw - i);
                let row_j = j * w + (k0 + bw - j);
                let dot = dot::<FUSED>(&self.data[row_i..row_i + len], &self.data[row_j..row_j + len]);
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
                j += 1;
            }
        }
        // The wide factor is also kept in single precision for the substitutions: they
        // only read it, and half the bytes is half the memory traffic. It preconditions
        // an L-BFGS solve that stops on the force tolerance, so its precision sets the
        // iteration count, not the answer (the same count was measured).
        let l32 = if FUSED { self.data.iter().map(|&v| v as f32).collect() } else { Vec::new() };
        Ok(BandCholesky { l: self, l32 })
    }
}

/// The four dot products of `a` with each of `b`, all of `a`'s length, as fused
/// multiply-adds (inline only into code compiled for FMA).
#[inline(always)]
fn dot4(a: &[f64], b: [&[f64]; 4]) -> [f64; 4] {
    let mut acc = [[0.0f64; 8]; 4];
    let chunks = a.len() / 8;
    for c in 0..chunks {
        let x = &a[c * 8..c * 8 + 8];
        for m in 0..4 {
            let y = &b[m][c * 8..c * 8 + 8];
            for k in 0..8 {
                acc[m][k] = x[k].mul_add(y[k], acc[m][k]);
            }
        }
    }
    std::array::from_fn(|m| {
        let mut s = 0.0;
        for k in chunks * 8..a.len() {
            s = a[k].mul_add(b[m][k], s);
        }
        let v = &acc[m];
        s + ((v[0] + v[4]) + (v[2] + v[6])) + ((v[1] + v[5]) + (v[3] + v[7]))
    })
}

/// Whether a band this wide is worth the AVX2/FMA kernels, and the CPU has them. Narrow
/// bands (the cable and the loop) always take the portable kernels, so their arithmetic,
/// and so their trajectories, do not depend on the CPU; the sheet's factor differs in its
/// last bits between CPUs with and without FMA (it only preconditions a solve that stops
/// on the force tolerance).
fn fused_kernels(bw: usize) -> bool {
    /// Below this half-bandwidth the dot products are too short to gain.
    const MIN_BANDWIDTH: usize = 64;
    #[cfg(target_arch = "x86_64")]
    {
        bw >= MIN_BANDWIDTH && std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma")
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        let _ = bw;
        false
    }
}

/// Cholesky factor of a [`BandMatrix`].
#[derive(Clone, Debug)]
pub(crate) struct BandCholesky {
    l: BandMatrix,
    /// `l` in single precision, for the fused substitutions; empty otherwise.
    l32: Vec<f32>,
}

impl BandCholesky {
    pub(crate) fn dim(&self) -> usize {
        self.l.n
    }

    /// Solves `A·x = b` in place (`b` becomes `x`).
    pub(crate) fn solve_in_place(&self, b: &mut [f64]) {
        // The single-precision copy exists only when the factor was made by the fused
        // kernels, that is after `fused_kernels` found AVX2 and FMA.
        if !self.l32.is_empty() {
            #[cfg(target_arch = "x86_64")]
            // SAFETY: the CPU has AVX2 and FMA (see above).
            #[allow(unsafe_code)]
            return unsafe { self.solve_fma(b) };
        }
        self.solve::<false>(b)
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    fn solve_fma(&self, b: &mut [f64]) {
        self.solve::<true>(b)
    }

    #[inline(always)]
    fn solve<const FUSED: bool>(&self, b: &mut [f64]) {
        let n = self.l.n;
        let bw = self.l.bw;
        let w = bw + 1;
        let data = &self.l.data;
        let d32 = &self.l32;
        // Forward: L·y = b.
        for i in 0..n {
            let k0 = i.saturating_sub(bw);
            let row = i * w + (k0 + bw - i);
            let s = if FUSED {
                dot32(&d32[row..row + (i - k0)], &b[k0..i])
            } else {
                dot::<false>(&data[row..row + (i - k0)], &b[k0..i])
            };
            b[i] = (b[i] - s) / data[i * w + bw];
        }
        // Backward: Lᵀ·x = y, as column updates over contiguous rows of L.
        for i in (0..n).rev() {
            let xi = b[i] / data[i * w + bw];
            b[i] = xi;
            let k0 = i.saturating_sub(bw);
            let row = i * w + (k0 + bw - i);
            if FUSED {
                for (bk, lik) in b[k0..i].iter_mut().zip(&d32[row..row + (i - k0)]) {
                    *bk = (-f64::from(*lik)).mul_add(xi, *bk);
                }
            } else {
                for (bk, lik) in b[k0..i].iter_mut().zip(&data[row..row + (i - k0)]) {
                    *bk -= lik * xi;
                }
            }
        }
    }
}

/// A dot product of the single-precision factor with a vector, accumulated in double
/// precision with fused multiply-adds (inline only into code compiled for FMA). Kept apart
/// from `dot::<true>`: one kernel generic over the factor's precision made the sheet's step
/// 4 % slower (`examples/sheet_profile.rs`, 4.80 against 4.59 ms).
#[inline(always)]
fn dot32(a: &[f32], b: &[f64]) -> f64 {
    let mut acc = [0.0f64; 16];
    let (ca, cb) = (a.chunks_exact(16), b.chunks_exact(16));
    let (ra, rb) = (ca.remainder(), cb.remainder());
    for (x, y) in ca.zip(cb) {
        for k in 0..16 {
            acc[k] = f64::from(x[k]).mul_add(y[k], acc[k]);
        }
    }
    let mut s = 0.0;
    for (x, y) in ra.iter().zip(rb) {
        s += f64::from(*x) * y;
    }
    s + acc.iter().sum::<f64>()
}

/// Dot product with independent accumulators so that it vectorises: four products at a
/// time, or sixteen fused multiply-adds (four AVX2 registers) with `FUSED`, which must only
/// be inlined into code compiled for FMA (otherwise `mul_add` is a slow library call).
#[inline(always)]
fn dot<const FUSED: bool>(a: &[f64], b: &[f64]) -> f64 {
    if FUSED {
        let mut acc = [0.0f64; 16];
        let (ca, cb) = (a.chunks_exact(16), b.chunks_exact(16));
        let (ra, rb) = (ca.remainder(), cb.remainder());
        for (x, y) in ca.zip(cb) {
            for k in 0..16 {
                acc[k] = x[k].mul_add(y[k], acc[k]);
            }
        }
        let mut s = 0.0;
        for (x, y) in ra.iter().zip(rb) {
            s = x.mul_add(*y, s);
        }
        let mut lanes = [0.0f64; 4];
        for (k, v) in acc.iter().enumerate() {
            lanes[k % 4] += v;
        }
        return s + (lanes[0] + lanes[2]) + (lanes[1] + lanes[3]);
    }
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

    /// A band wide enough for the AVX2/FMA kernels (where the CPU has them): the blocked
    /// factor matches the portable one and the single-precision substitutions solve the
    /// system to what f32 storage allows.
    #[test]
    #[allow(clippy::needless_range_loop)]
    fn the_wide_band_kernels_agree_with_the_portable_ones() {
        let (n, bw) = (400, 90);
        assert!(bw >= 64, "the test must take the fused path where the CPU has it");
        let mut a = BandMatrix::zeros(n, bw);
        for i in 0..n {
            for j in i.saturating_sub(bw)..=i {
                // Diagonally dominant, with a smooth off-diagonal profile.
                let v = if i == j { 4.0 * bw as f64 } else { ((i * 7 + j * 13) % 11) as f64 / 11.0 - 0.5 };
                a.add(i, j, v);
            }
        }
        let x_true: Vec<f64> = (0..n).map(|i| (i as f64 * 0.11).cos()).collect();
        let b: Vec<f64> = (0..n)
            .map(|i| {
                let lo = i.saturating_sub(bw);
                let hi = (i + bw).min(n - 1);
                (lo..=hi).map(|j| a.data[a.index(i.max(j), i.min(j))] * x_true[j]).sum()
            })
            .collect();
        let portable = match a.clone().factor::<false>() {
            Ok(c) => c,
            Err((e, _)) => panic!("portable factorisation failed: {e}"),
        };
        let chosen = match a.into_cholesky() {
            Ok(c) => c,
            Err((e, _)) => panic!("factorisation failed: {e}"),
        };
        for (p, c) in portable.l.data.iter().zip(&chosen.l.data) {
            assert!((p - c).abs() <= 1e-12 * p.abs().max(1.0), "{p} vs {c}");
        }
        let mut x = b.clone();
        chosen.solve_in_place(&mut x);
        let worst = x.iter().zip(&x_true).map(|(x, t)| (x - t).abs()).fold(0.0, f64::max);
        assert!(worst < 1e-5, "solution off by {worst}");
        let mut x = b;
        portable.solve::<false>(&mut x);
        let worst = x.iter().zip(&x_true).map(|(x, t)| (x - t).abs()).fold(0.0, f64::max);
        assert!(worst < 1e-12, "portable solution off by {worst}");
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
