//! Honest evaluation: the SPN against "no change" (ĉ_{k+1} = c̄_k) and a linear
//! point-Jacobian predictor (Δc ≈ J_c·u, least squares), one step ahead and over
//! occluded rollouts where each predictor feeds on its own output.

use nalgebra::{DMatrix, DVector, Matrix3, MatrixXx3, Vector3};
use serde::{Deserialize, Serialize};

use crate::dataset::{mean_point_error, PredictInput, Sample};
use crate::error::{PredictorError, Result};
use crate::predictor::Predictor;

/// Δc ≈ J_c u with J_c ∈ R^{3N×3}, fitted by least squares on training transitions.
#[derive(Clone, Debug)]
pub struct LinearJacobian {
    /// J_c, 3N×3.
    pub jacobian: MatrixXx3<f64>,
}

/// 3N of the transitions a model is fitted on (`what`, for the error), checked to be the
/// same for every c̄_k and c̄_{k+1}.
fn coordinates_of(train: &[Sample], what: &str) -> Result<usize> {
    let first = train.first().ok_or_else(|| PredictorError::InvalidDataset(format!("no samples to fit {what}")))?;
    let n3 = first.c_next.len() * 3;
    if train.iter().any(|s| s.c_next.len() * 3 != n3 || s.input.c_k.len() * 3 != n3) {
        return Err(PredictorError::InvalidDataset("samples differ in N".into()));
    }
    Ok(n3)
}

impl LinearJacobian {
    /// J_c = (Σ Δc uᵀ)(Σ u uᵀ)⁻¹ over `train`.
    pub fn fit(train: &[Sample]) -> Result<Self> {
        let n3 = coordinates_of(train, "J_c")?;
        let mut uu = Matrix3::<f64>::zeros();
        let mut cu = MatrixXx3::<f64>::zeros(n3);
        for s in train {
            let u = Vector3::from(s.input.u_k);
            uu += u * u.transpose();
            for (j, (a, b)) in s.input.c_k.iter().zip(&s.c_next).enumerate() {
                for ax in 0..3 {
                    let d = b[ax] - a[ax];
                    for c in 0..3 {
                        cu[(3 * j + ax, c)] += d * u[c];
                    }
                }
            }
        }
        let inv = uu
            .cholesky()
            .ok_or_else(|| PredictorError::InvalidDataset("Σ u uᵀ is singular: u does not excite all axes".into()))?
            .inverse();
        Ok(Self { jacobian: cu * inv })
    }

    /// J_c from its 3N rows (point j's x, y, z rows are 3j, 3j + 1, 3j + 2), as a model
    /// package stores it; the rows must be finite and exactly 3N.
    pub fn from_rows(rows: &[[f64; 3]], n_points: usize) -> Result<Self> {
        if rows.len() != 3 * n_points {
            return Err(PredictorError::Incompatible(format!(
                "the stored J_c has {} rows; {n_points} points of x, y, z need {}",
                rows.len(),
                3 * n_points
            )));
        }
        if let Some(i) = rows.iter().position(|r| !r.iter().all(|v| v.is_finite())) {
            return Err(PredictorError::NonFinite(format!("row {i} of the stored J_c")));
        }
        Ok(Self { jacobian: MatrixXx3::from_fn(rows.len(), |r, c| rows[r][c]) })
    }

    /// J_c's 3N rows, for the model package.
    pub fn rows(&self) -> Vec<[f64; 3]> {
        self.jacobian.row_iter().map(|r| [r[0], r[1], r[2]]).collect()
    }

    /// N: the points J_c maps u onto.
    pub fn n_points(&self) -> usize {
        self.jacobian.nrows() / 3
    }

    /// c_k + J_c u_k.
    pub fn predict(&self, input: &PredictInput) -> Vec<[f64; 3]> {
        let u = Vector3::from(input.u_k);
        input
            .c_k
            .iter()
            .enumerate()
            .map(|(j, p)| {
                let mut q = *p;
                for (ax, v) in q.iter_mut().enumerate() {
                    *v += (0..3).map(|c| self.jacobian[(3 * j + ax, c)] * u[c]).sum::<f64>();
                }
                q
            })
            .collect()
    }
}

/// The ridge of [`AffineModel::fit`], as a fraction of the state's mean spread: the
/// z-columns of FᵀF get λ = ρ·mean_i Σ_k (z_ki − z̄_i)². On the experiments' camera
/// babbling (1 200 transitions) the held-out rollouts at h = 1, 5, 10 and 20 changed by
/// under 6 % between ρ = 10⁻⁴ and 10⁻² on the cable, the loop and the sheet, and grew by
/// up to 15 % at 10⁻¹, where the state term shrinks towards the linear J_c model
/// (experiments/analysis/babbling_models.py).
pub const AFFINE_RIDGE: f64 = 1e-3;

/// ĉ_{k+1} = c̄_k + J_c u_k + A (z_k − z̄) + b with z_k = (c̄_k, r_k) ∈ R^{3N+3}: the
/// least-squares affine model of one step, ridge-regularised in the state (not in u, so
/// that its J_c is the least-squares one given the state).
#[derive(Clone, Debug, PartialEq)]
pub struct AffineModel {
    /// J_c, 3N×3.
    pub jacobian: MatrixXx3<f64>,
    /// A, 3N×(3N + 3): the state term.
    pub state: DMatrix<f64>,
    /// z̄, 3N + 3: the training split's mean state.
    pub state_mean: DVector<f64>,
    /// b, 3N.
    pub offset: DVector<f64>,
}

/// An [`AffineModel`] as a model package stores it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AffineParts {
    /// J_c's 3N rows (point j's x, y, z rows are 3j, 3j + 1, 3j + 2).
    pub jacobian: Vec<[f64; 3]>,
    /// A's 3N rows of 3N + 3: the state is c̄_k's points, x, y, z each, then r_k.
    pub state: Vec<Vec<f64>>,
    pub state_mean: Vec<f64>,
    pub offset: Vec<f64>,
}

fn state_of(input: &PredictInput) -> DVector<f64> {
    DVector::from_iterator(input.c_k.len() * 3 + 3, input.c_k.iter().flatten().chain(&input.r_k).copied())
}

impl AffineModel {
    /// The ridge least-squares fit on `train` ([`AFFINE_RIDGE`]).
    pub fn fit(train: &[Sample]) -> Result<Self> {
        let n3 = coordinates_of(train, "the affine model")?;
        let nz = n3 + 3;
        let mut mean = DVector::<f64>::zeros(nz);
        for s in train {
            mean += state_of(&s.input);
        }
        mean /= train.len() as f64;
        // Features f = (u, z − z̄, 1); targets Δc.
        let nf = 3 + nz + 1;
        let mut ff = DMatrix::<f64>::zeros(nf, nf);
        let mut fy = DMatrix::<f64>::zeros(nf, n3);
        let mut f = DVector::<f64>::zeros(nf);
        let mut y = DVector::<f64>::zeros(n3);
        for s in train {
            f.rows_mut(0, 3).copy_from(&Vector3::from(s.input.u_k));
            f.rows_mut(3, nz).copy_from(&(state_of(&s.input) - &mean));
            f[nf - 1] = 1.0;
            for (j, (a, b)) in s.input.c_k.iter().zip(&s.c_next).enumerate() {
                for ax in 0..3 {
                    y[3 * j + ax] = b[ax] - a[ax];
                }
            }
            ff.ger(1.0, &f, &f, 1.0);
            fy.ger(1.0, &f, &y, 1.0);
        }
        let spread = (3..3 + nz).map(|i| ff[(i, i)]).sum::<f64>() / nz as f64;
        let ridge = AFFINE_RIDGE * spread.max(f64::MIN_POSITIVE);
        for i in 3..3 + nz {
            ff[(i, i)] += ridge;
        }
        let w = ff
            .cholesky()
            .ok_or_else(|| PredictorError::InvalidDataset("the affine model's normal equations are singular: u does not excite all axes".into()))?
            .solve(&fy);
        if w.iter().any(|v| !v.is_finite()) {
            return Err(PredictorError::InvalidDataset("the affine model's fit is not finite".into()));
        }
        Ok(Self {
            jacobian: MatrixXx3::from_fn(n3, |r, c| w[(c, r)]),
            state: DMatrix::from_fn(n3, nz, |r, c| w[(3 + c, r)]),
            state_mean: mean,
            offset: DVector::from_fn(n3, |r, _| w[(nf - 1, r)]),
        })
    }

    /// N: the points the model predicts.
    pub fn n_points(&self) -> usize {
        self.jacobian.nrows() / 3
    }

    /// ĉ_{k+1} for one input of N points.
    pub fn predict(&self, input: &PredictInput) -> Vec<[f64; 3]> {
        let step = &self.jacobian * Vector3::from(input.u_k) + &self.state * (state_of(input) - &self.state_mean) + &self.offset;
        input.c_k.iter().enumerate().map(|(j, p)| [p[0] + step[3 * j], p[1] + step[3 * j + 1], p[2] + step[3 * j + 2]]).collect()
    }

    /// The stored form.
    pub fn parts(&self) -> AffineParts {
        AffineParts {
            jacobian: self.jacobian.row_iter().map(|r| [r[0], r[1], r[2]]).collect(),
            state: self.state.row_iter().map(|r| r.iter().copied().collect()).collect(),
            state_mean: self.state_mean.iter().copied().collect(),
            offset: self.offset.iter().copied().collect(),
        }
    }

    /// From the stored form, checked against N: 3N rows of J_c, 3N rows of 3N + 3 in A,
    /// 3N + 3 means and 3N offsets, every value finite.
    pub fn from_parts(parts: &AffineParts, n_points: usize) -> Result<Self> {
        let (n3, nz) = (3 * n_points, 3 * n_points + 3);
        let jacobian = LinearJacobian::from_rows(&parts.jacobian, n_points)?.jacobian;
        if parts.state.len() != n3 || parts.state.iter().any(|r| r.len() != nz) {
            return Err(PredictorError::Incompatible(format!(
                "the affine state term is not {n3} rows of {nz} ({n_points} points of x, y, z, then r_k)"
            )));
        }
        if parts.state_mean.len() != nz || parts.offset.len() != n3 {
            return Err(PredictorError::Incompatible(format!(
                "the affine model has {} state means and {} offsets; N = {n_points} needs {nz} and {n3}",
                parts.state_mean.len(),
                parts.offset.len()
            )));
        }
        if parts.state.iter().flatten().chain(&parts.state_mean).chain(&parts.offset).any(|v| !v.is_finite()) {
            return Err(PredictorError::NonFinite("a value of the stored affine model".into()));
        }
        Ok(Self {
            jacobian,
            state: DMatrix::from_fn(n3, nz, |r, c| parts.state[r][c]),
            state_mean: DVector::from_column_slice(&parts.state_mean),
            offset: DVector::from_column_slice(&parts.offset),
        })
    }
}

/// Mean per-point error (m) of the three predictors at one horizon.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct ErrorRow {
    /// Steps predicted without observations (1 = one step ahead).
    pub horizon: usize,
    /// How many start points were averaged.
    pub rollouts: usize,
    pub spn_m: f64,
    pub no_change_m: f64,
    pub linear_m: f64,
}

/// Errors at each requested horizon.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct EvalReport {
    pub rows: Vec<ErrorRow>,
}

/// Evaluates on one contiguous held-out trajectory (sample i+1 starts where sample
/// i ends). For horizon H, every `stride`-th start s rolls H steps on the true
/// r_k and u_k but on its own predicted shapes, and is scored against c_{s+H}.
pub fn evaluate(
    predictor: &Predictor,
    linear: &LinearJacobian,
    trajectory: &[Sample],
    horizons: &[usize],
    stride: usize,
) -> Result<EvalReport> {
    let stride = stride.max(1);
    let mut rows = Vec::with_capacity(horizons.len());
    for &h in horizons {
        if h == 0 || h > trajectory.len() {
            return Err(PredictorError::InvalidInput(format!(
                "horizon {h} does not fit a trajectory of {} samples",
                trajectory.len()
            )));
        }
        let starts: Vec<usize> = (0..=trajectory.len() - h).step_by(stride).collect();
        let mut spn: Vec<PredictInput> = starts.iter().map(|&s| trajectory[s].input.clone()).collect();
        let mut lin: Vec<Vec<[f64; 3]>> = spn.iter().map(|i| i.c_k.clone()).collect();
        for step in 0..h {
            // Advance every rollout one step at once: one batch per step.
            let mut next = Vec::with_capacity(spn.len());
            for chunk in spn.chunks(256) {
                next.extend(predictor.predict_batch(chunk)?);
            }
            for (((inp, shape), l), &s) in spn.iter_mut().zip(next).zip(lin.iter_mut()).zip(&starts) {
                let now = &trajectory[s + step].input;
                *l = linear.predict(&PredictInput { c_k: l.clone(), r_k: now.r_k, u_k: now.u_k });
                inp.c_k = shape;
                if let Some(following) = trajectory.get(s + step + 1) {
                    inp.r_k = following.input.r_k;
                    inp.u_k = following.input.u_k;
                }
            }
        }
        let count = starts.len().max(1) as f64;
        let mut row = ErrorRow { horizon: h, rollouts: starts.len(), spn_m: 0.0, no_change_m: 0.0, linear_m: 0.0 };
        for (i, &s) in starts.iter().enumerate() {
            let truth = &trajectory[s + h - 1].c_next;
            row.spn_m += mean_point_error(&spn[i].c_k, truth) / count;
            row.linear_m += mean_point_error(&lin[i], truth) / count;
            row.no_change_m += mean_point_error(&trajectory[s].input.c_k, truth) / count;
        }
        rows.push(row);
    }
    Ok(EvalReport { rows })
}

impl EvalReport {
    /// A Markdown table of the rows, errors in mm.
    pub fn markdown(&self) -> String {
        let mut s = String::from("| horizon | rollouts | SPN (mm) | no change (mm) | linear J_c (mm) |\n|---|---|---|---|---|\n");
        for r in &self.rows {
            s.push_str(&format!(
                "| {} | {} | {:.3} | {:.3} | {:.3} |\n",
                r.horizon,
                r.rollouts,
                r.spn_m * 1e3,
                r.no_change_m * 1e3,
                r.linear_m * 1e3
            ));
        }
        s
    }
}
