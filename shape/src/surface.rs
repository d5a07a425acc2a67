//! Surface features z = f(x, y): LSM (eqs. 19, 69–72) and MLS (eq. 61, Algorithm 2).
//!
//! Unlike curves, the sites (x_i, y_i) move with the sheet, so the design matrix D of
//! eq. (80) changes every frame and the normal equations are solved per frame, by Cholesky
//! on preallocated buffers. x, y are first mapped to [0, 1]² by the spec's fixed box.

#![allow(non_snake_case)]

use crate::basis::BasisKind;
use crate::curve::mls_weight;
use crate::error::FitError;
use crate::linalg::{cholesky_solve_packed, packed};
use crate::pca;
use crate::spec::{FeatureSpec, FitMethod, NormBox, PcaBasis};
use nalgebra::Point3;

#[derive(Debug, Clone)]
pub(crate) struct SurfaceFitter {
    method: FitMethod,
    basis: BasisKind,
    nx: usize,
    ny: usize,
    /// (n_x+1)(n_y+1) unknowns.
    q: usize,
    n_points: usize,
    norm: NormBox,
    support_radius: f64,
    ridge: f64,
    V: Option<PcaBasis>,
    // Scratch, sized once.
    u: Vec<f64>,
    v: Vec<f64>,
    bx: Vec<f64>,
    by: Vec<f64>,
    /// D, N×q row-major (eq. 80).
    D: Vec<f64>,
    /// D_i D_iᵀ packed, N×q(q+1)/2.
    outer: Vec<f64>,
    /// ω(ε_ki), N×N.
    weights: Vec<f64>,
    gram: Vec<f64>,
    rhs: Vec<f64>,
}

impl SurfaceFitter {
    pub(crate) fn new(spec: &FeatureSpec) -> Result<Self, FitError> {
        let nx = spec.order();
        let ny = spec.order_y().unwrap_or(1);
        let q = (nx + 1) * (ny + 1);
        let n = spec.num_points();
        let tri = q * (q + 1) / 2;
        let mls = spec.method() == FitMethod::Mls;
        let V = if mls {
            let m = spec.pca_components().unwrap_or(1);
            Some(spec.pca_basis().cloned().unwrap_or_else(|| pca::dct(n, m)))
        } else {
            None
        };
        Ok(SurfaceFitter {
            method: spec.method(),
            basis: spec.basis(),
            nx,
            ny,
            q,
            n_points: n,
            norm: spec.normalisation().unwrap_or(NormBox::UNIT),
            support_radius: spec.support_radius().unwrap_or(1.0),
            ridge: spec.ridge(),
            V,
            u: vec![0.0; n],
            v: vec![0.0; n],
            bx: vec![0.0; nx + 1],
            by: vec![0.0; ny + 1],
            D: vec![0.0; n * q],
            outer: if mls { vec![0.0; n * tri] } else { Vec::new() },
            weights: if mls { vec![0.0; n * n] } else { Vec::new() },
            gram: vec![0.0; tri],
            rhs: vec![0.0; q],
        })
    }

    /// D_i = [B_{0,nx}(x)B_{0,ny}(y), …, B_{nx,nx}(x)B_{ny,ny}(y)], eq. (80), index j(n_y+1)+l.
    #[inline]
    fn design_row(basis: BasisKind, u: f64, v: f64, bx: &mut [f64], by: &mut [f64], row: &mut [f64]) {
        basis.eval(u, bx);
        basis.eval(v, by);
        let mut idx = 0;
        for &a in bx.iter() {
            for &b in by.iter() {
                row[idx] = a * b;
                idx += 1;
            }
        }
    }

    fn fill_design(&mut self, points: &[Point3<f64>]) {
        let q = self.q;
        for (i, p) in points.iter().enumerate() {
            let (u, v) = self.norm.normalise(p.x, p.y);
            self.u[i] = u;
            self.v[i] = v;
            Self::design_row(self.basis, u, v, &mut self.bx, &mut self.by, &mut self.D[i * q..(i + 1) * q]);
        }
    }

    /// Fits one frame into `out`. No allocation.
    pub(crate) fn apply(&mut self, points: &[Point3<f64>], out: &mut [f64]) -> Result<(), FitError> {
        self.fill_design(points);
        match self.method {
            FitMethod::Lsm => self.apply_lsm(points, out),
            FitMethod::Mls => self.apply_mls(points, out),
        }
    }

    fn apply_lsm(&mut self, points: &[Point3<f64>], out: &mut [f64]) -> Result<(), FitError> {
        // eq. (72): (DᵀD) s = Dᵀz, by Cholesky.
        let q = self.q;
        self.gram.fill(0.0);
        self.rhs.fill(0.0);
        for (row, p) in self.D.chunks_exact(q).zip(points) {
            for a in 0..q {
                let ra = row[a];
                self.rhs[a] += ra * p.z;
                let base = packed(a, 0);
                for b in 0..=a {
                    self.gram[base + b] += ra * row[b];
                }
            }
        }
        for a in 0..q {
            self.gram[packed(a, a)] += self.ridge;
        }
        cholesky_solve_packed(&mut self.gram, q, &mut self.rhs, "DᵀD")?;
        out[..q].copy_from_slice(&self.rhs);
        Ok(())
    }

    fn apply_mls(&mut self, points: &[Point3<f64>], out: &mut [f64]) -> Result<(), FitError> {
        let q = self.q;
        let n = self.n_points;
        let tri = q * (q + 1) / 2;
        let Some(V) = self.V.as_ref() else {
            return Err(FitError::Calibration("MLS surface without a PCA basis".into()));
        };
        let m = V.cols;
        // D_i D_iᵀ once per frame; each node's DᵀWD is then a weighted sum of them.
        for (row, o) in self.D.chunks_exact(q).zip(self.outer.chunks_exact_mut(tri)) {
            for a in 0..q {
                let base = packed(a, 0);
                for b in 0..=a {
                    o[base + b] = row[a] * row[b];
                }
            }
        }
        // Algorithm 2, step 1: ε_ki = ‖(x_k,y_k) − (x_i,y_i)‖ / d, symmetric in k, i.
        let d = self.support_radius;
        for k in 0..n {
            self.weights[k * n + k] = mls_weight(0.0, d);
            for i in 0..k {
                let (du, dv) = (self.u[k] - self.u[i], self.v[k] - self.v[i]);
                let w = mls_weight((du * du + dv * dv).sqrt(), d);
                self.weights[k * n + i] = w;
                self.weights[i * n + k] = w;
            }
        }
        out.fill(0.0);
        for k in 0..n {
            self.gram.fill(0.0);
            self.rhs.fill(0.0);
            let mut weighted = 0;
            let wk = &self.weights[k * n..(k + 1) * n];
            for i in 0..n {
                let w = wk[i];
                if w <= 0.0 {
                    continue;
                }
                weighted += 1;
                for (g, o) in self.gram.iter_mut().zip(&self.outer[i * tri..(i + 1) * tri]) {
                    *g += w * o;
                }
                let wz = w * points[i].z;
                for (r, dval) in self.rhs.iter_mut().zip(&self.D[i * q..(i + 1) * q]) {
                    *r += wz * dval;
                }
            }
            if weighted < q && self.ridge == 0.0 {
                return Err(FitError::MlsWindowTooSmall { node: k, weighted, needed: q });
            }
            for a in 0..q {
                self.gram[packed(a, a)] += self.ridge;
            }
            // Step 3: φ(x_k, y_k) = (DᵀWD)⁻¹ DᵀWz, solved, not inverted.
            cholesky_solve_packed(&mut self.gram, q, &mut self.rhs, "DᵀWD")?;
            // Steps 4–6: s = vec(Π V), accumulated node by node (eq. 22).
            for c in 0..m {
                let vkc = V.get(k, c);
                for (s, phi) in out[c * q..(c + 1) * q].iter_mut().zip(&self.rhs) {
                    *s += vkc * phi;
                }
            }
        }
        Ok(())
    }

    /// ẑ at `sites`: for LSM any sites; for MLS the N sites the features were fitted on, in
    /// order, since Π's column k belongs to node k.
    pub(crate) fn reconstruct_at(&self, features: &[f64], sites: &[Point3<f64>]) -> Result<Vec<Point3<f64>>, FitError> {
        let q = self.q;
        let mut bx = vec![0.0; self.nx + 1];
        let mut by = vec![0.0; self.ny + 1];
        let mut row = vec![0.0; q];
        let mut phi = vec![0.0; q];
        if let (FitMethod::Mls, Some(V)) = (self.method, &self.V) {
            if sites.len() != self.n_points {
                return Err(FitError::PointCount { expected: self.n_points, got: sites.len() });
            }
            let m = V.cols;
            let mut out = Vec::with_capacity(sites.len());
            for (k, p) in sites.iter().enumerate() {
                let (u, v) = self.norm.normalise(p.x, p.y);
                Self::design_row(self.basis, u, v, &mut bx, &mut by, &mut row);
                phi.fill(0.0);
                for c in 0..m {
                    let vkc = V.get(k, c);
                    for (f, s) in phi.iter_mut().zip(&features[c * q..(c + 1) * q]) {
                        *f += vkc * s;
                    }
                }
                let z: f64 = row.iter().zip(&phi).map(|(a, b)| a * b).sum();
                out.push(Point3::new(p.x, p.y, z));
            }
            Ok(out)
        } else {
            Ok(sites
                .iter()
                .map(|p| {
                    let (u, v) = self.norm.normalise(p.x, p.y);
                    Self::design_row(self.basis, u, v, &mut bx, &mut by, &mut row);
                    let z: f64 = row.iter().zip(features).map(|(a, b)| a * b).sum();
                    Point3::new(p.x, p.y, z)
                })
                .collect())
        }
    }
}
