//! Honest evaluation: the SPN against "no change" (ĉ_{k+1} = c̄_k) and a linear
//! point-Jacobian predictor (Δc ≈ J_c·u, least squares), one step ahead and over
//! occluded rollouts where each predictor feeds on its own output.

use nalgebra::{Matrix3, MatrixXx3, Vector3};
use serde::Serialize;

use crate::dataset::{mean_point_error, PredictInput, Sample};
use crate::error::{PredictorError, Result};
use crate::predictor::Predictor;

/// Δc ≈ J_c u with J_c ∈ R^{3N×3}, fitted by least squares on training transitions.
#[derive(Clone, Debug)]
pub struct LinearJacobian {
    /// J_c, 3N×3.
    pub jacobian: MatrixXx3<f64>,
}

impl LinearJacobian {
    /// J_c = (Σ Δc uᵀ)(Σ u uᵀ)⁻¹ over `train`.
    pub fn fit(train: &[Sample]) -> Result<Self> {
        let first = train.first().ok_or_else(|| PredictorError::InvalidDataset("no samples to fit J_c".into()))?;
        let n3 = first.c_next.len() * 3;
        let mut uu = Matrix3::<f64>::zeros();
        let mut cu = MatrixXx3::<f64>::zeros(n3);
        for s in train {
            if s.c_next.len() * 3 != n3 || s.input.c_k.len() * 3 != n3 {
                return Err(PredictorError::InvalidDataset("samples differ in N".into()));
            }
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
