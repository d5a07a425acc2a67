//! Curve features (centerline, contour) as fixed linear operators.
//!
//! Curves are resampled to N equidistant points, so ρ_i = (i-1)/(N-1) is fixed, and so are
//! the basis rows B_i of eq. (65) and the MLS weights ω(ε_i) of eq. (13), which depend only
//! on ρ. Hence both LSM (eq. 68) and MLS followed by PCA (eqs. 17–18) are linear maps from
//! the points to s, fixed by the spec. They are computed once here, each weighted least
//! squares problem by a QR factorisation of W^{1/2}B (never an explicit inverse), and a
//! fit is then one small matrix product. Because Bᵀ W B = (bᵀ W b) ⊗ E_3 (eq. 65's
//! Kronecker structure), the three coordinates share one scalar operator.

#![allow(non_snake_case)]

use crate::basis::mls_weight;
use crate::error::FitError;
use crate::pca;
use crate::spec::{rho, FeatureSpec, FitMethod};
use nalgebra::{DMatrix, Point3};

/// Pivots of R smaller than this times the largest are treated as rank loss.
const RANK_TOL: f64 = 1e-12;


/// s = L c per coordinate, and ĉ = G s per coordinate.
#[derive(Debug, Clone)]
pub(crate) struct CurveOperator {
    /// R: rows of L, so s has 3R entries, s[3r + a] for coordinate a.
    rows: usize,
    n_points: usize,
    /// L, stored N×R (column i of L contiguous) so that one pass over the points updates
    /// all 3R independent accumulators: the loop is throughput-bound, not latency-bound.
    fit: Vec<f64>,
    /// G, N×R row-major.
    rebuild: Vec<f64>,
    /// vec(Π̄ V), subtracted from every fit (zero without a PCA mean).
    offset: Vec<f64>,
    /// The points rebuilt from Π̄ alone, added to every reconstruction.
    mean_points: Vec<Point3<f64>>,
}

impl CurveOperator {
    pub(crate) fn new(spec: &FeatureSpec) -> Result<Self, FitError> {
        let n_points = spec.num_points();
        let q = spec.order() + 1;
        let Bm = basis_matrix(spec, n_points, q);
        match spec.method() {
            FitMethod::Lsm => {
                // eq. (68) by QR of B (scalar part of eq. 65).
                let ones = vec![1.0; n_points];
                let op = weighted_ls_operator(&Bm, &ones, spec.ridge(), "BᵀB")?;
                Ok(CurveOperator {
                    rows: q,
                    n_points,
                    fit: op.as_slice().to_vec(),
                    rebuild: row_major(&Bm),
                    offset: vec![0.0; 3 * q],
                    mean_points: vec![Point3::origin(); n_points],
                })
            }
            FitMethod::Mls => {
                let d = spec.support_radius().unwrap_or(f64::NAN);
                let m = spec.pca_components().unwrap_or(1);
                let V = spec.pca_basis().cloned().unwrap_or_else(|| pca::dct(n_points, m));
                let rows = q * m;
                let mut fit = DMatrix::<f64>::zeros(rows, n_points);
                let mut w = vec![0.0; n_points];
                for k in 0..n_points {
                    let rk = rho(k, n_points);
                    for (i, wi) in w.iter_mut().enumerate() {
                        *wi = mls_weight(rk - rho(i, n_points), d);
                    }
                    let weighted = w.iter().filter(|&&x| x > 0.0).count();
                    if weighted < q && spec.ridge() == 0.0 {
                        return Err(FitError::MlsWindowTooSmall { node: k, weighted, needed: q });
                    }
                    // ϑ(ρ_k) = A_k c̄, eq. (17).
                    let A_k = weighted_ls_operator(&Bm, &w, spec.ridge(), "BᵀWB")?;
                    // Π̃[:, c] = Σ_k ϑ(ρ_k) V[k, c]: the PCA product folded into the operator.
                    for c in 0..m {
                        let v = V.get(k, c);
                        if v != 0.0 {
                            let mut block = fit.view_mut((c * q, 0), (q, n_points));
                            block += &A_k * v;
                        }
                    }
                }
                // ĉ_k = Σ_j σ̂_j(ρ_k) B_j(ρ_k), σ̂(ρ_k) = Σ_c Π̃[:, c] V[k, c].
                let mut rebuild = DMatrix::<f64>::zeros(n_points, rows);
                for k in 0..n_points {
                    for c in 0..m {
                        for j in 0..q {
                            rebuild[(k, c * q + j)] = V.get(k, c) * Bm[(k, j)];
                        }
                    }
                }
                if fit.iter().any(|x| !x.is_finite()) {
                    return Err(FitError::NonFiniteResult);
                }
                // Centred PCA: s = vec((Π − Π̄) V), Π̂ = Π̄ + Π̃ Vᵀ. Π̄ has rows 3j + axis.
                let mut offset = vec![0.0; 3 * rows];
                let mut mean_points = vec![Point3::origin(); n_points];
                if let Some(mean) = spec.pca_mean() {
                    let pr = 3 * q;
                    for c in 0..m {
                        for k in 0..n_points {
                            let v = V.get(k, c);
                            for r in 0..pr {
                                offset[c * pr + r] += mean[k * pr + r] * v;
                            }
                        }
                    }
                    for (k, p) in mean_points.iter_mut().enumerate() {
                        for j in 0..q {
                            let b = Bm[(k, j)];
                            p.x += b * mean[k * pr + 3 * j];
                            p.y += b * mean[k * pr + 3 * j + 1];
                            p.z += b * mean[k * pr + 3 * j + 2];
                        }
                    }
                }
                Ok(CurveOperator {
                    rows,
                    n_points,
                    fit: fit.as_slice().to_vec(),
                    rebuild: row_major(&rebuild),
                    offset,
                    mean_points,
                })
            }
        }
    }

    /// s[3r + a] = Σ_i L[r, i] c_i[a]. No allocation.
    #[inline]
    pub(crate) fn apply(&self, points: &[Point3<f64>], out: &mut [f64]) {
        debug_assert_eq!(points.len(), self.n_points);
        out.copy_from_slice(&self.offset);
        for s in out.iter_mut() {
            *s = -*s;
        }
        // nalgebra stores L column-major: column i (the weights of point i) is contiguous.
        for (col, p) in self.fit.chunks_exact(self.rows).zip(points) {
            for (l, s) in col.iter().zip(out.chunks_exact_mut(3)) {
                s[0] += l * p.x;
                s[1] += l * p.y;
                s[2] += l * p.z;
            }
        }
    }

    pub(crate) fn reconstruct(&self, features: &[f64]) -> Vec<Point3<f64>> {
        self.rebuild
            .chunks_exact(self.rows)
            .zip(&self.mean_points)
            .map(|(g, mean)| {
                let mut p = *mean;
                for (gr, s) in g.iter().zip(features.chunks_exact(3)) {
                    p.x += gr * s[0];
                    p.y += gr * s[1];
                    p.z += gr * s[2];
                }
                p
            })
            .collect()
    }
}

/// B_{j,n}(ρ_i) as an N×(n+1) matrix.
fn basis_matrix(spec: &FeatureSpec, n_points: usize, q: usize) -> DMatrix<f64> {
    let mut Bm = DMatrix::<f64>::zeros(n_points, q);
    let mut row = vec![0.0; q];
    for i in 0..n_points {
        spec.basis().eval(rho(i, n_points), &mut row);
        for j in 0..q {
            Bm[(i, j)] = row[j];
        }
    }
    Bm
}

/// The q×N operator A with A c = argmin_s Σ w_i (B_i s − c_i)² + λ‖s‖², from a thin QR of
/// [W^{1/2} B; √λ I]: A = R⁻¹ Q_topᵀ W^{1/2}, by back substitution.
pub(crate) fn weighted_ls_operator(
    Bm: &DMatrix<f64>,
    w: &[f64],
    ridge: f64,
    context: &'static str,
) -> Result<DMatrix<f64>, FitError> {
    let (n, q) = Bm.shape();
    let extra = if ridge > 0.0 { q } else { 0 };
    let mut A = DMatrix::<f64>::zeros(n + extra, q);
    for (i, wi) in w.iter().enumerate().take(n) {
        let s = wi.sqrt();
        for j in 0..q {
            A[(i, j)] = s * Bm[(i, j)];
        }
    }
    for j in 0..extra {
        A[(n + j, j)] = ridge.sqrt();
    }
    if A.nrows() < q {
        return Err(FitError::Singular { context });
    }
    let qr = A.qr();
    let R = qr.r();
    let max = R.diagonal().iter().fold(0.0f64, |a, v| a.max(v.abs()));
    if max.partial_cmp(&0.0) != Some(std::cmp::Ordering::Greater) || R.diagonal().iter().any(|v| v.abs() <= RANK_TOL * max) {
        return Err(FitError::Singular { context });
    }
    let Q = qr.q();
    let Qt_top = Q.rows(0, n).transpose();
    let mut op = R.solve_upper_triangular(&Qt_top).ok_or(FitError::Singular { context })?;
    for (i, wi) in w.iter().enumerate().take(n) {
        op.column_mut(i).scale_mut(wi.sqrt());
    }
    if op.iter().any(|v| !v.is_finite()) {
        return Err(FitError::Singular { context });
    }
    Ok(op)
}

fn row_major(m: &DMatrix<f64>) -> Vec<f64> {
    m.transpose().as_slice().to_vec()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn weight_of_eq13() {
        assert!((mls_weight(0.0, 1.0) - 2.0 / 3.0).abs() < 1e-15);
        // continuous at ε = 0.5: both branches give 1/6
        assert!((mls_weight(0.5, 1.0) - 1.0 / 6.0).abs() < 1e-12);
        assert!((mls_weight(0.5 + 1e-12, 1.0) - 1.0 / 6.0).abs() < 1e-9);
        assert_eq!(mls_weight(1.0, 1.0), 0.0);
        assert_eq!(mls_weight(-2.0, 1.0), 0.0);
        assert!(mls_weight(0.3, 1.0) > mls_weight(0.6, 1.0));
    }

    #[test]
    fn constant_weight_operator_is_lsm_operator() {
        // MLS reduces to LSM when ω is constant (§III-B): same normal equations at every node.
        let n = 40;
        let mut Bm = DMatrix::zeros(n, 4);
        let mut row = [0.0; 4];
        for i in 0..n {
            crate::BasisKind::Bernstein.eval(rho(i, n), &mut row);
            for j in 0..4 {
                Bm[(i, j)] = row[j];
            }
        }
        let lsm = weighted_ls_operator(&Bm, &vec![1.0; n], 0.0, "t").unwrap();
        let constant = weighted_ls_operator(&Bm, &vec![2.0 / 3.0; n], 0.0, "t").unwrap();
        assert!((lsm - constant).abs().max() < 1e-12);
    }

    #[test]
    fn too_few_rows_is_singular() {
        let Bm = DMatrix::from_element(3, 3, 1.0);
        assert!(matches!(
            weighted_ls_operator(&Bm, &[1.0, 1.0, 1.0], 0.0, "t"),
            Err(FitError::Singular { .. })
        ));
        // A ridge makes it solvable.
        assert!(weighted_ls_operator(&Bm, &[1.0, 1.0, 1.0], 1e-3, "t").is_ok());
    }
}
