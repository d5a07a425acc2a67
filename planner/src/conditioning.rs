//! The shape-manipulability index Q3 of eq. (39) and its analytic gradient.

#![allow(non_snake_case)]

use nalgebra::{Matrix3, SymmetricEigen, Vector3};

use crate::jacobian::Jacobian;

/// Upper bound reported for Q3. `JᵀJ` with a zero eigenvalue has an infinite
/// condition number; reporting a capped number keeps logs and objectives
/// finite (JSON has no infinity) while still being unmistakably singular.
pub const Q3_CAP: f64 = 1e24;

/// Eigen-analysis of `JᵀJ` (3×3, symmetric positive semi-definite).
#[derive(Debug, Clone, PartialEq)]
pub struct Conditioning {
    /// Eigenvalues of `JᵀJ`, ascending.
    pub eigenvalues: Vector3<f64>,
    /// Singular values of `J`, descending (square roots of the eigenvalues).
    pub singular_values: Vector3<f64>,
    /// Q3 of eq. (39), capped at [`Q3_CAP`].
    pub q3: f64,
}

/// Sorted eigen-decomposition of a symmetric 3×3 matrix: eigenvalues ascending
/// and the matching unit eigenvectors as columns.
fn sorted_eigen(G: Matrix3<f64>) -> (Vector3<f64>, Matrix3<f64>) {
    let eig = SymmetricEigen::new(G);
    let mut order = [0usize, 1, 2];
    order.sort_by(|&a, &b| eig.eigenvalues[a].total_cmp(&eig.eigenvalues[b]));
    let values = Vector3::new(
        eig.eigenvalues[order[0]],
        eig.eigenvalues[order[1]],
        eig.eigenvalues[order[2]],
    );
    let vectors = Matrix3::from_columns(&[
        eig.eigenvectors.column(order[0]).into_owned(),
        eig.eigenvectors.column(order[1]).into_owned(),
        eig.eigenvectors.column(order[2]).into_owned(),
    ]);
    (values, vectors)
}

/// `(λmax/λmin)²` with λmin floored so that the ratio never exceeds
/// `sqrt(Q3_CAP)`. Returns `(q3, floored)`.
fn capped_ratio_sq(lambda_min: f64, lambda_max: f64) -> (f64, bool) {
    let ratio_cap = Q3_CAP.sqrt();
    if !lambda_max.is_finite() || lambda_max <= 0.0 {
        return (Q3_CAP, true);
    }
    if lambda_min * ratio_cap <= lambda_max {
        return (Q3_CAP, true);
    }
    let rho = lambda_max / lambda_min;
    (rho * rho, false)
}

/// Eigen-analysis of `JᵀJ`; Q3 is eq. (39). Non-finite entries give Q3 = cap.
pub fn analyse(J: &Jacobian) -> Conditioning {
    if J.iter().any(|v| !v.is_finite()) {
        return Conditioning {
            eigenvalues: Vector3::zeros(),
            singular_values: Vector3::zeros(),
            q3: Q3_CAP,
        };
    }
    let G: Matrix3<f64> = J.transpose() * J;
    let (values, _) = sorted_eigen(G);
    let (q3, _) = capped_ratio_sq(values[0], values[2]);
    let sv = |v: f64| v.max(0.0).sqrt();
    Conditioning {
        eigenvalues: values,
        singular_values: Vector3::new(sv(values[2]), sv(values[1]), sv(values[0])),
        q3,
    }
}

/// Q3 of eq. (39) for `J`, capped at [`Q3_CAP`].
pub fn manipulability_q3(J: &Jacobian) -> f64 {
    analyse(J).q3
}

/// Q3 and its gradient for a Jacobian stored column-major in `x` (p rows,
/// 3 columns). The gradient is written into `grad` (same layout), *added* with
/// factor `weight`.
///
/// With ρ = λmax/λmin and ∂λ_i/∂J = 2·J·v_i·v_iᵀ (valid where the eigenvalues
/// are distinct, DESIGN.md), ∂Q3/∂J = (4ρ/λmin)·J·(v_max v_maxᵀ − ρ·v_min v_minᵀ).
/// Where λmin is floored (singular J) the capped Q3 is flat and the gradient
/// is zero.
pub(crate) fn q3_with_gradient(x: &[f64], p: usize, weight: f64, grad: &mut [f64]) -> f64 {
    let col = |c: usize| &x[c * p..(c + 1) * p];
    let mut G = Matrix3::zeros();
    for a in 0..3 {
        for b in a..3 {
            let v: f64 = col(a).iter().zip(col(b)).map(|(u, w)| u * w).sum();
            G[(a, b)] = v;
            G[(b, a)] = v;
        }
    }
    if G.iter().any(|v| !v.is_finite()) {
        return Q3_CAP;
    }
    let (values, vectors) = sorted_eigen(G);
    let (q3, floored) = capped_ratio_sq(values[0], values[2]);
    if floored {
        return q3;
    }
    let rho = (values[2] / values[0]).max(1.0);
    let v_min = vectors.column(0);
    let v_max = vectors.column(2);
    // M = v_max v_maxᵀ − ρ v_min v_minᵀ, gradient = (4ρ/λmin) J M.
    let M: Matrix3<f64> = v_max * v_max.transpose() - (v_min * v_min.transpose()) * rho;
    let scale = weight * 4.0 * rho / values[0];
    for b in 0..3 {
        let out = &mut grad[b * p..(b + 1) * p];
        for a in 0..3 {
            let m = M[(a, b)] * scale;
            if m != 0.0 {
                for (o, j) in out.iter_mut().zip(col(a)) {
                    *o += m * j;
                }
            }
        }
    }
    q3
}

#[cfg(test)]
mod tests {
    use super::*;

    fn jac(p: usize, f: impl Fn(usize, usize) -> f64) -> Jacobian {
        Jacobian::from_fn(p, f)
    }

    #[test]
    fn isotropic_jacobian_has_q3_one() {
        let mut J = Jacobian::zeros(4);
        J[(0, 0)] = 2.0;
        J[(1, 1)] = 2.0;
        J[(2, 2)] = 2.0;
        approx::assert_relative_eq!(manipulability_q3(&J), 1.0, epsilon = 1e-12);
    }

    #[test]
    fn q3_is_condition_number_of_jtj_squared() {
        let mut J = Jacobian::zeros(3);
        J[(0, 0)] = 3.0;
        J[(1, 1)] = 1.0;
        J[(2, 2)] = 0.5;
        // λ = 9, 1, 0.25 → (9/0.25)² = 1296.
        approx::assert_relative_eq!(manipulability_q3(&J), 1296.0, max_relative = 1e-10);
    }

    #[test]
    fn singular_and_nan_jacobians_are_capped_not_nan() {
        let mut J = Jacobian::zeros(3);
        J[(0, 0)] = 1.0;
        assert_eq!(manipulability_q3(&J), Q3_CAP);
        assert_eq!(manipulability_q3(&Jacobian::zeros(3)), Q3_CAP);
        J[(1, 1)] = f64::NAN;
        assert_eq!(manipulability_q3(&J), Q3_CAP);
    }

    #[test]
    fn analytic_gradient_matches_finite_differences() {
        let J = jac(5, |i, j| {
            ((i * 3 + j) as f64 * 0.7).sin() + if i == j { 1.5 } else { 0.0 }
        });
        let x: Vec<f64> = J.as_slice().to_vec();
        let mut g = vec![0.0; x.len()];
        let q0 = q3_with_gradient(&x, 5, 1.0, &mut g);
        approx::assert_relative_eq!(q0, manipulability_q3(&J), max_relative = 1e-9);
        for k in 0..x.len() {
            let h = 1e-6;
            let mut xp = x.clone();
            xp[k] += h;
            let mut xm = x.clone();
            xm[k] -= h;
            let mut scratch = vec![0.0; x.len()];
            let fd = (q3_with_gradient(&xp, 5, 1.0, &mut scratch)
                - q3_with_gradient(&xm, 5, 1.0, &mut scratch))
                / (2.0 * h);
            approx::assert_relative_eq!(g[k], fd, max_relative = 1e-5, epsilon = 1e-6);
        }
    }
}
