//! A discrete elastic body and its quasi-static equilibrium solver.
//!
//! The body is a set of nodes whose equilibrium shape minimises the potential
//! energy P (§II-A: purely elastic, inertia and viscosity neglected):
//!
//!   P(x) = Σ_springs k/2·(|x_b − x_a| − L)²          stretching
//!        + Σ_bends   c/2·|x_a − 2·x_b + x_c|²          bending (flat/straight rest shape)
//!        + Σ_nodes   m·g·z                             gravity
//!
//! with some nodes fixed in the world and some held rigidly by the gripper.
//! Equilibrium is ∂P/∂x = 0 on the free nodes (the extremum condition a(s, r) = 0
//! of §II-B). It is found from the previous state by a Newton-type method on a
//! banded Hessian with a backtracking line search on P.

use nalgebra::{Matrix3, Vector3};

use crate::band::{BandCholesky, BandMatrix};
use crate::error::SimError;
use crate::scenario::SolverParams;

/// Stretching term: k/2·(|x_b − x_a| − rest)².
#[derive(Clone, Copy, Debug)]
pub(crate) struct Spring {
    pub a: usize,
    pub b: usize,
    pub rest_m: f64,
    pub stiffness_npm: f64,
}

/// Bending term: coeff/2·|x_a − 2·x_b + x_c|² (zero for a straight or flat rest
/// shape), or with `axis` = n only the component along n: coeff/2·(n·(x_a − 2·x_b + x_c))²,
/// which penalises bending out of a rest plane with normal n and is invariant to
/// rotations within that plane.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Bend {
    pub a: usize,
    pub b: usize,
    pub c: usize,
    pub coeff_npm: f64,
    pub axis: Option<Vector3<f64>>,
}

impl Bend {
    /// The bent vector the energy measures (full, or projected on the axis).
    #[inline]
    fn measure(&self, v: Vector3<f64>) -> Vector3<f64> {
        match self.axis {
            Some(n) => n * n.dot(&v),
            None => v,
        }
    }
}

/// What holds a node.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) enum Role {
    Free,
    Fixed,
    /// Held by the gripper at `gripper + offset`.
    Held(Vector3<f64>),
}

/// Statistics of one equilibrium solve.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub(crate) struct SolveStats {
    pub iterations: usize,
    pub factorizations: usize,
    pub residual_n: f64,
}

#[derive(Clone, Debug)]
pub(crate) struct Body {
    pub positions: Vec<Vector3<f64>>,
    roles: Vec<Role>,
    /// First of the three dof indices of each free node.
    dof_of: Vec<Option<usize>>,
    n_dof: usize,
    bandwidth: usize,
    springs: Vec<Spring>,
    bends: Vec<Bend>,
    /// Gravity force on each node, N.
    weight_n: Vec<Vector3<f64>>,
    exact_newton: bool,
    factor: Option<BandCholesky>,
    factor_stale: bool,
    /// Gripper point of the last equilibrium.
    gripper: Option<Vector3<f64>>,
    /// Recent (gripper move, node displacement) pairs, newest last, for the predictor.
    history: Vec<(Vector3<f64>, Vec<Vector3<f64>>)>,
    /// L-BFGS correction pairs (s, y, 1/sᵀy) relative to the current factor. They
    /// outlive a solve: the Hessian changes little between steps, so what was
    /// learnt about the factor's error stays useful.
    memory: Vec<(Vec<f64>, Vec<f64>, f64)>,
}

impl Body {
    /// `order` lists every node once; free nodes get their dofs in this order,
    /// which sets the bandwidth of the Hessian.
    #[allow(clippy::too_many_arguments)]
    pub(crate) fn new(
        positions: Vec<Vector3<f64>>,
        roles: Vec<Role>,
        springs: Vec<Spring>,
        bends: Vec<Bend>,
        masses_kg: &[f64],
        gravity_mps2: f64,
        order: &[usize],
        solver: &SolverParams,
    ) -> Body {
        let n = positions.len();
        let mut dof_of: Vec<Option<usize>> = vec![None; n];
        let mut n_dof = 0;
        for &node in order {
            if roles[node] == Role::Free && dof_of[node].is_none() {
                dof_of[node] = Some(n_dof);
                n_dof += 3;
            }
        }
        let mut bandwidth = 0usize;
        let mut widen = |p: usize, q: usize| {
            if let (Some(dp), Some(dq)) = (dof_of[p], dof_of[q]) {
                bandwidth = bandwidth.max(dp.abs_diff(dq) + 2);
            }
        };
        for s in &springs {
            widen(s.a, s.b);
        }
        for b in &bends {
            widen(b.a, b.b);
            widen(b.b, b.c);
            widen(b.a, b.c);
        }
        if n_dof > 0 {
            bandwidth = bandwidth.max(2).min(n_dof - 1);
        }
        let weight_n = masses_kg
            .iter()
            .map(|m| Vector3::new(0.0, 0.0, -m * gravity_mps2))
            .collect();
        let exact_newton = BandMatrix::factor_work(n_dof, bandwidth) <= solver.exact_newton_max_work;
        Body {
            positions,
            roles,
            dof_of,
            n_dof,
            bandwidth,
            springs,
            bends,
            weight_n,
            exact_newton,
            factor: None,
            factor_stale: true,
            gripper: None,
            history: Vec::new(),
            memory: Vec::new(),
        }
    }

    /// Puts the body back to a previous equilibrium (after a failed move).
    pub(crate) fn restore(&mut self, positions: Vec<Vector3<f64>>, gripper: &Vector3<f64>) {
        self.positions = positions;
        self.place_held(gripper);
        self.gripper = Some(*gripper);
        self.history.clear();
        self.memory.clear();
    }

    /// Warm start for a move of the gripper by `dr`: the node displacement
    /// that the recent moves predict, Σ a_j·ΔX_j with a from the least-squares
    /// fit dr ≈ Σ a_j·dr_j. Along a smooth quasi-static path this removes the
    /// first-order part of the change, so the solve starts close to the answer.
    fn predicted_displacement(&self, dr: &Vector3<f64>) -> Option<Vec<Vector3<f64>>> {
        let k = self.history.len();
        if k == 0 || dr.norm() == 0.0 {
            return None;
        }
        let mut gram = Matrix3::identity();
        let mut rhs = Vector3::zeros();
        let mut trace = 0.0;
        for i in 0..k {
            for j in 0..k {
                gram[(i, j)] = self.history[i].0.dot(&self.history[j].0);
            }
            rhs[i] = self.history[i].0.dot(dr);
            trace += gram[(i, i)];
        }
        for i in 0..k {
            gram[(i, i)] += 1e-6 * trace;
        }
        let a = gram.cholesky()?.solve(&rhs);
        if !a.iter().all(|v| v.is_finite() && v.abs() <= 10.0) {
            return None;
        }
        let mut out = vec![Vector3::zeros(); self.positions.len()];
        for (j, (_, dx)) in self.history.iter().enumerate() {
            for (o, d) in out.iter_mut().zip(dx) {
                *o += d * a[j];
            }
        }
        Some(out)
    }

    #[cfg(test)]
    pub(crate) fn is_free(&self, node: usize) -> bool {
        self.dof_of[node].is_some()
    }

    pub(crate) fn dof_count(&self) -> usize {
        self.n_dof
    }

    pub(crate) fn bandwidth(&self) -> usize {
        self.bandwidth
    }

    pub(crate) fn uses_exact_newton(&self) -> bool {
        self.exact_newton
    }

    /// Moves the held nodes rigidly with the gripper point.
    pub(crate) fn place_held(&mut self, gripper: &Vector3<f64>) {
        for (x, role) in self.positions.iter_mut().zip(&self.roles) {
            if let Role::Held(offset) = role {
                *x = gripper + offset;
            }
        }
    }

    /// Total potential energy P, J.
    pub(crate) fn energy_j(&self) -> f64 {
        let x = &self.positions;
        let mut e = 0.0;
        for s in &self.springs {
            let l = (x[s.b] - x[s.a]).norm();
            e += 0.5 * s.stiffness_npm * (l - s.rest_m).powi(2);
        }
        for b in &self.bends {
            let v = b.measure(x[b.a] - 2.0 * x[b.b] + x[b.c]);
            e += 0.5 * b.coeff_npm * v.norm_squared();
        }
        for (xi, w) in x.iter().zip(&self.weight_n) {
            e -= w.dot(xi);
        }
        e
    }

    /// ∂P/∂x for every node (prescribed nodes included: that is their reaction).
    fn gradient_nodes(&self, out: &mut [Vector3<f64>]) {
        let x = &self.positions;
        for (o, w) in out.iter_mut().zip(&self.weight_n) {
            *o = -w;
        }
        for s in &self.springs {
            let e = x[s.b] - x[s.a];
            let l = e.norm();
            if l > 0.0 {
                let f = e * (s.stiffness_npm * (l - s.rest_m) / l);
                out[s.b] += f;
                out[s.a] -= f;
            }
        }
        for b in &self.bends {
            let v = b.measure(x[b.a] - 2.0 * x[b.b] + x[b.c]) * b.coeff_npm;
            out[b.a] += v;
            out[b.b] -= 2.0 * v;
            out[b.c] += v;
        }
    }

    fn gather(&self, nodes: &[Vector3<f64>], out: &mut [f64]) {
        for (node, dof) in self.dof_of.iter().enumerate() {
            if let Some(d) = dof {
                out[*d] = nodes[node].x;
                out[d + 1] = nodes[node].y;
                out[d + 2] = nodes[node].z;
            }
        }
    }

    fn scatter(&self, dofs: &[f64], out: &mut [Vector3<f64>]) {
        for (node, dof) in self.dof_of.iter().enumerate() {
            out[node] = match dof {
                Some(d) => Vector3::new(dofs[*d], dofs[d + 1], dofs[d + 2]),
                None => Vector3::zeros(),
            };
        }
    }

    /// Largest residual force component on a free node, N.
    pub(crate) fn residual_n(&self) -> f64 {
        let mut g = vec![Vector3::zeros(); self.positions.len()];
        self.gradient_nodes(&mut g);
        self.max_free(&g)
    }

    fn max_free(&self, g: &[Vector3<f64>]) -> f64 {
        self.dof_of
            .iter()
            .zip(g)
            .filter(|(d, _)| d.is_some())
            .map(|(_, v)| v.amax())
            .fold(0.0, f64::max)
    }

    fn add_block(&self, h: &mut BandMatrix, p: usize, q: usize, block: &Matrix3<f64>) {
        let (Some(dp), Some(dq)) = (self.dof_of[p], self.dof_of[q]) else {
            return;
        };
        if p == q {
            for r in 0..3 {
                for c in 0..=r {
                    h.add(dp + r, dp + c, block[(r, c)]);
                }
            }
        } else {
            for r in 0..3 {
                for c in 0..3 {
                    h.add(dp + r, dq + c, block[(r, c)]);
                }
            }
        }
    }

    /// Hessian of P on the free dofs. With `projected`, each spring's transverse
    /// term is clipped at zero under compression, which keeps the matrix positive
    /// semi-definite away from equilibrium (the step is still checked for
    /// descent on the true energy).
    fn assemble_hessian(&self, projected: bool) -> BandMatrix {
        let mut h = BandMatrix::zeros(self.n_dof, self.bandwidth);
        let x = &self.positions;
        let identity = Matrix3::identity();
        for s in &self.springs {
            let e = x[s.b] - x[s.a];
            let l = e.norm();
            if l <= 0.0 {
                continue;
            }
            let n = e / l;
            let nn = n * n.transpose();
            let transverse = if projected { (1.0 - s.rest_m / l).max(0.0) } else { 1.0 - s.rest_m / l };
            let block = (nn + (identity - nn) * transverse) * s.stiffness_npm;
            self.add_block(&mut h, s.a, s.a, &block);
            self.add_block(&mut h, s.b, s.b, &block);
            self.add_block(&mut h, s.b, s.a, &(-block));
        }
        for b in &self.bends {
            let nodes = [b.a, b.b, b.c];
            let weights = [1.0, -2.0, 1.0];
            let shape = match b.axis {
                Some(n) => n * n.transpose(),
                None => identity,
            };
            for i in 0..3 {
                for j in 0..=i {
                    let block = shape * (b.coeff_npm * weights[i] * weights[j]);
                    let (p, q) = (nodes[i], nodes[j]);
                    if p == q {
                        self.add_block(&mut h, p, p, &block);
                    } else {
                        self.add_block(&mut h, p, q, &block);
                    }
                }
            }
        }
        h
    }

    fn factor_hessian(&self) -> Result<BandCholesky, SimError> {
        // The exact Hessian gives quadratic convergence near a stable equilibrium,
        // where it is positive definite. Where it is not (compressed springs far
        // from equilibrium), fall back to the projected one, regularised by a
        // growing diagonal shift if even that is singular.
        if let Ok(c) = self.assemble_hessian(false).into_cholesky() {
            return Ok(c);
        }
        let mut shift = 0.0;
        loop {
            let mut h = self.assemble_hessian(true);
            let scale = h.max_diagonal().max(1e-12);
            if shift > 0.0 {
                h.add_to_diagonal(shift);
            }
            match h.into_cholesky() {
                Ok(c) => return Ok(c),
                Err((err, _)) => {
                    shift = if shift == 0.0 { 1e-10 * scale } else { shift * 100.0 };
                    if shift > 1e-2 * scale {
                        return Err(err);
                    }
                }
            }
        }
    }

    /// P(x + α·δ) − P(x), computed term by term so that it stays accurate when
    /// the change is far below the round-off of P itself (near convergence).
    fn energy_change(&self, step: &[Vector3<f64>], alpha: f64) -> f64 {
        let x = &self.positions;
        let mut de = 0.0;
        for s in &self.springs {
            let e = x[s.b] - x[s.a];
            let de_vec = (step[s.b] - step[s.a]) * alpha;
            let l = e.norm();
            let l_new = (e + de_vec).norm();
            let sum = l + l_new;
            if sum > 0.0 {
                let dl = de_vec.dot(&(2.0 * e + de_vec)) / sum;
                de += 0.5 * s.stiffness_npm * dl * (l_new + l - 2.0 * s.rest_m);
            }
        }
        for b in &self.bends {
            let v = b.measure(x[b.a] - 2.0 * x[b.b] + x[b.c]);
            let dv = b.measure((step[b.a] - 2.0 * step[b.b] + step[b.c]) * alpha);
            de += 0.5 * b.coeff_npm * dv.dot(&(2.0 * v + dv));
        }
        for (d, w) in step.iter().zip(&self.weight_n) {
            de -= alpha * w.dot(d);
        }
        de
    }

    /// Minimises P over the free nodes with the held nodes at `gripper + offset`.
    /// On error the positions are left wherever the iteration was; callers keep
    /// a copy to roll back.
    pub(crate) fn solve(
        &mut self,
        gripper: &Vector3<f64>,
        params: &SolverParams,
        force_exact: bool,
    ) -> Result<SolveStats, SimError> {
        let start_positions = self.positions.clone();
        let dr = self.gripper.map(|g| gripper - g);
        self.place_held(gripper);
        let mut stats = SolveStats::default();
        if self.n_dof == 0 {
            self.gripper = Some(*gripper);
            return Ok(stats);
        }
        if let Some(pred) = dr.as_ref().and_then(|dr| self.predicted_displacement(dr)) {
            let plain = self.positions.clone();
            let plain_energy = self.energy_j();
            for ((x, p), dof) in self.positions.iter_mut().zip(&pred).zip(&self.dof_of) {
                if dof.is_some() {
                    *x += p;
                }
            }
            let predicted_energy = self.energy_j();
            if !(predicted_energy.is_finite() && predicted_energy < plain_energy) {
                self.positions = plain;
            }
        }
        let result = self.minimise(params, force_exact, &mut stats);
        if result.is_ok() {
            if let Some(dr) = dr.filter(|d| d.norm() > 0.0) {
                let dx: Vec<Vector3<f64>> =
                    self.positions.iter().zip(&start_positions).map(|(a, b)| a - b).collect();
                if self.history.len() == 3 {
                    self.history.remove(0);
                }
                self.history.push((dr, dx));
            }
            self.gripper = Some(*gripper);
        }
        result.map(|()| stats)
    }

    fn minimise(&mut self, params: &SolverParams, force_exact: bool, stats: &mut SolveStats) -> Result<(), SimError> {
        let nodes = self.positions.len();
        let mut g_nodes = vec![Vector3::zeros(); nodes];
        let mut step_nodes = vec![Vector3::zeros(); nodes];
        let mut g = vec![0.0; self.n_dof];
        let mut g_prev = vec![0.0; self.n_dof];
        let mut d = vec![0.0; self.n_dof];
        let mut memory = std::mem::take(&mut self.memory);
        if self.exact_newton || force_exact {
            memory.clear();
        }
        let mut last_step: Option<Vec<f64>> = None;
        let mut fresh = false;
        let mut since_factor = 0usize;
        let exact = self.exact_newton || force_exact;
        loop {
            self.gradient_nodes(&mut g_nodes);
            let residual = self.max_free(&g_nodes);
            if !residual.is_finite() {
                return Err(SimError::NonFinite("equilibrium residual"));
            }
            stats.residual_n = residual;
            self.gather(&g_nodes, &mut g);
            if let Some(s) = last_step.take() {
                // L-BFGS pair from the step just taken; kept only with positive curvature.
                let y: Vec<f64> = g.iter().zip(&g_prev).map(|(a, b)| a - b).collect();
                let sy: f64 = s.iter().zip(&y).map(|(a, b)| a * b).sum();
                if sy > 1e-300 && params.lbfgs_memory > 0 {
                    if memory.len() == params.lbfgs_memory {
                        memory.remove(0);
                    }
                    memory.push((s, y, 1.0 / sy));
                }
            }
            if residual <= params.force_tolerance_n {
                self.memory = memory;
                return Ok(());
            }
            if stats.iterations >= params.max_iterations {
                return Err(SimError::NotConverged {
                    iterations: stats.iterations,
                    residual_n: residual,
                    tolerance_n: params.force_tolerance_n,
                    reason: "iteration limit reached",
                });
            }
            stats.iterations += 1;
            // Large bodies keep one factorisation across iterations and steps
            // (the Hessian barely changes between 1 mm moves) and rebuild it when
            // it stops paying off.
            if exact
                || self.factor.is_none()
                || self.factor_stale
                || since_factor >= params.refactor_after_iterations.max(1)
            {
                self.factor = Some(self.factor_hessian()?);
                self.factor_stale = false;
                stats.factorizations += 1;
                memory.clear();
                fresh = true;
                since_factor = 0;
            }
            since_factor += 1;
            let Some(factor) = self.factor.as_ref() else {
                return Err(SimError::Factorization { pivot: 0 });
            };
            if factor.dim() != self.n_dof {
                return Err(SimError::Factorization { pivot: 0 });
            }
            two_loop(&g, &memory, factor, &mut d);
            let mut slope: f64 = g.iter().zip(&d).map(|(a, b)| a * b).sum();
            if slope.is_nan() || slope >= 0.0 {
                // The correction pairs spoiled the direction: fall back to the factor alone.
                memory.clear();
                two_loop(&g, &memory, factor, &mut d);
                slope = g.iter().zip(&d).map(|(a, b)| a * b).sum();
            }
            if !slope.is_finite() {
                return Err(SimError::NonFinite("search direction"));
            }
            self.scatter(&d, &mut step_nodes);
            // Backtracking with the Armijo condition on the exact energy change.
            let mut alpha = 1.0;
            let mut accepted = false;
            if slope < 0.0 {
                while alpha > 1e-12 {
                    let de = self.energy_change(&step_nodes, alpha);
                    if de.is_finite() && de <= 1e-4 * alpha * slope {
                        accepted = true;
                        break;
                    }
                    alpha *= 0.5;
                }
            }
            if !accepted {
                if !fresh {
                    // An old factorisation may no longer describe the energy: rebuild it here.
                    self.factor_stale = true;
                    continue;
                }
                return Err(SimError::NotConverged {
                    iterations: stats.iterations,
                    residual_n: residual,
                    tolerance_n: params.force_tolerance_n,
                    reason: "line search found no decrease",
                });
            }
            for (x, s) in self.positions.iter_mut().zip(&step_nodes) {
                *x += s * alpha;
            }
            g_prev.copy_from_slice(&g);
            last_step = Some(d.iter().map(|v| v * alpha).collect());
            fresh = false;
        }
    }
}

/// L-BFGS two-loop recursion with the banded factor as the initial inverse
/// Hessian; writes the descent direction −H⁻¹·g into `d`.
fn two_loop(g: &[f64], memory: &[(Vec<f64>, Vec<f64>, f64)], factor: &BandCholesky, d: &mut [f64]) {
    d.copy_from_slice(g);
    let mut alphas = vec![0.0; memory.len()];
    for (k, (s, y, rho)) in memory.iter().enumerate().rev() {
        let a = rho * s.iter().zip(d.iter()).map(|(a, b)| a * b).sum::<f64>();
        alphas[k] = a;
        for (di, yi) in d.iter_mut().zip(y) {
            *di -= a * yi;
        }
    }
    factor.solve_in_place(d);
    for (k, (s, y, rho)) in memory.iter().enumerate() {
        let b = rho * y.iter().zip(d.iter()).map(|(a, b)| a * b).sum::<f64>();
        for (di, si) in d.iter_mut().zip(s) {
            *di += (alphas[k] - b) * si;
        }
    }
    for di in d.iter_mut() {
        *di = -*di;
    }
}
