//! Builders of the four objects (rest shape, energy terms, boundary conditions)
//! and their shared geometry: how to resample N ordered points from the nodes
//! and how to draw them.

use std::f64::consts::PI;

use nalgebra::{Point3, Vector3};
use serde::{Deserialize, Serialize};

use crate::body::{Bend, Body, Role, Spring};
use crate::error::SimError;
use crate::scenario::{
    CableParams, EndCondition, LoopParams, ObjectParams, PlateParams, Scenario, SheetGrasp,
    SheetParams,
};

/// Shape of an object's node set, enough to resample and render it from the
/// node positions alone (e.g. from a `WorldSnapshot` received over the network).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub enum Geometry {
    /// A tube of `radius_m` along the node polyline. Ordered points start at
    /// node `start` and run by decreasing index (`reversed`) or increasing index.
    Tube {
        /// Number of nodes.
        nodes: usize,
        /// Tube radius, m.
        radius_m: f64,
        /// Closed loop (the last node joins the first).
        closed: bool,
        /// Node where the ordered points start (the gripper's node).
        start: usize,
        /// Walk by decreasing node index.
        reversed: bool,
    },
    /// A `rows × cols` node grid (row-major), drawn as a triangle mesh.
    Grid {
        /// Node rows.
        rows: usize,
        /// Node columns.
        cols: usize,
    },
}

impl Geometry {
    /// Number of nodes this geometry expects.
    pub fn node_count(&self) -> usize {
        match *self {
            Geometry::Tube { nodes, .. } => nodes,
            Geometry::Grid { rows, cols } => rows * cols,
        }
    }

    /// `n` ordered points resampled from `nodes`.
    ///
    /// - Open tube (cable): equidistant in arc length from the gripper end
    ///   (i = 0) to the clamped end (i = n−1), both ends included.
    /// - Closed tube (loop): equidistant in arc length around the loop,
    ///   starting at the pinched node, the start not repeated.
    /// - Grid (sheet, plate): a `a × b` lattice with `a·b = n`, `a` the largest
    ///   divisor of n not above √n, uniformly spaced in material coordinates;
    ///   ordered row by row from the fixed edge (plate: top edge), each row by
    ///   increasing column.
    pub fn sample(&self, nodes: &[Point3<f64>], n: usize) -> Result<Vec<Point3<f64>>, SimError> {
        if n < 2 {
            return Err(SimError::InvalidInput(format!("need at least 2 sample points, got {n}")));
        }
        if nodes.len() != self.node_count() {
            return Err(SimError::InvalidInput(format!(
                "geometry expects {} nodes, got {}",
                self.node_count(),
                nodes.len()
            )));
        }
        match *self {
            Geometry::Tube { nodes: count, closed, start, reversed, .. } => {
                let walk: Vec<Point3<f64>> = (0..count + usize::from(closed))
                    .map(|k| {
                        let offset = k % count;
                        let idx = if reversed {
                            (start + count - offset) % count
                        } else {
                            (start + offset) % count
                        };
                        nodes[idx]
                    })
                    .collect();
                resample_polyline(&walk, n, closed)
            }
            Geometry::Grid { rows, cols } => {
                let (a, b) = lattice_shape(n);
                let mut out = Vec::with_capacity(n);
                for i in 0..a {
                    let u = if a == 1 { 0.0 } else { i as f64 / (a - 1) as f64 };
                    for j in 0..b {
                        let v = if b == 1 { 0.0 } else { j as f64 / (b - 1) as f64 };
                        out.push(bilinear(nodes, rows, cols, u, v));
                    }
                }
                Ok(out)
            }
        }
    }
}

/// `(a, b)` with `a·b = n` and `a` the largest divisor of n with `a ≤ √n`.
pub fn lattice_shape(n: usize) -> (usize, usize) {
    let mut a = 1;
    let mut k = 1;
    while k * k <= n {
        if n.is_multiple_of(k) {
            a = k;
        }
        k += 1;
    }
    (a, n / a)
}

fn bilinear(nodes: &[Point3<f64>], rows: usize, cols: usize, u: f64, v: f64) -> Point3<f64> {
    let fu = u * (rows - 1) as f64;
    let fv = v * (cols - 1) as f64;
    let i0 = (fu.floor() as usize).min(rows - 2);
    let j0 = (fv.floor() as usize).min(cols - 2);
    let tu = fu - i0 as f64;
    let tv = fv - j0 as f64;
    let p = |i: usize, j: usize| nodes[i * cols + j].coords;
    let top = p(i0, j0) * (1.0 - tv) + p(i0, j0 + 1) * tv;
    let bottom = p(i0 + 1, j0) * (1.0 - tv) + p(i0 + 1, j0 + 1) * tv;
    Point3::from(top * (1.0 - tu) + bottom * tu)
}

/// Resamples a polyline at `n` equidistant arc-length positions. For a closed
/// walk (last point = first) the n points split the loop into n equal arcs.
fn resample_polyline(walk: &[Point3<f64>], n: usize, closed: bool) -> Result<Vec<Point3<f64>>, SimError> {
    let mut cumulative = Vec::with_capacity(walk.len());
    let mut total = 0.0;
    cumulative.push(0.0);
    for w in walk.windows(2) {
        total += (w[1] - w[0]).norm();
        cumulative.push(total);
    }
    if !(total.is_finite() && total > 0.0) {
        return Err(SimError::NonFinite("object arc length"));
    }
    let spacing = if closed { total / n as f64 } else { total / (n - 1) as f64 };
    let mut out = Vec::with_capacity(n);
    let mut seg = 0;
    for k in 0..n {
        let s = (k as f64 * spacing).min(total);
        while seg + 2 < cumulative.len() && cumulative[seg + 1] < s {
            seg += 1;
        }
        let len = cumulative[seg + 1] - cumulative[seg];
        let t = if len > 0.0 { ((s - cumulative[seg]) / len).clamp(0.0, 1.0) } else { 0.0 };
        out.push(walk[seg] + (walk[seg + 1] - walk[seg]) * t);
    }
    Ok(out)
}

/// An object ready to solve: body, geometry, and the gripper point of its rest shape.
#[derive(Clone, Debug)]
pub(crate) struct Built {
    pub body: Body,
    pub geometry: Geometry,
    pub rest_gripper: Vector3<f64>,
}

pub(crate) fn build(scenario: &Scenario) -> Built {
    match &scenario.object {
        ObjectParams::Cable(p) => build_cable(p, scenario),
        ObjectParams::Loop(p) => build_loop(p, scenario),
        ObjectParams::Sheet(p) => build_sheet(p, scenario),
        ObjectParams::Plate(p) => build_plate(p, scenario),
    }
}

fn v3(a: [f64; 3]) -> Vector3<f64> {
    Vector3::new(a[0], a[1], a[2])
}

fn build_cable(p: &CableParams, scenario: &Scenario) -> Built {
    let n = p.nodes;
    let l0 = p.length_m / (n - 1) as f64;
    let dir = v3(p.direction).normalize();
    let origin = v3(p.fixed_end_m);
    let positions: Vec<Vector3<f64>> = (0..n).map(|i| origin + dir * (i as f64 * l0)).collect();
    let rest_gripper = positions[n - 1];
    let mut roles = vec![Role::Free; n];
    roles[0] = Role::Fixed;
    if p.fixed_end == EndCondition::Clamped {
        roles[1] = Role::Fixed;
    }
    roles[n - 1] = Role::Held(Vector3::zeros());
    if p.gripper_end == EndCondition::Clamped {
        roles[n - 2] = Role::Held(positions[n - 2] - rest_gripper);
    }
    let springs = (0..n - 1)
        .map(|i| Spring { a: i, b: i + 1, rest_m: l0, stiffness_npm: p.stretch_stiffness_n / l0 })
        .collect();
    // Discrete curvature κ ≈ (x_{i−1} − 2x_i + x_{i+1}) / l0², energy EI/2·κ²·l0 per node.
    let bend_coeff = p.bending_stiffness_nm2 / l0.powi(3);
    let bends = (1..n - 1)
        .map(|i| Bend { a: i - 1, b: i, c: i + 1, coeff_npm: bend_coeff, axis: None })
        .collect();
    let masses: Vec<f64> = (0..n)
        .map(|i| {
            let share = if i == 0 || i == n - 1 { 0.5 } else { 1.0 };
            share * p.mass_per_length_kgpm * l0
        })
        .collect();
    let order: Vec<usize> = (0..n).collect();
    let body = Body::new(
        positions, roles, springs, bends, &masses, scenario.gravity_mps2, &order, &scenario.solver,
    );
    Built {
        body,
        geometry: Geometry::Tube { nodes: n, radius_m: p.radius_m, closed: false, start: n - 1, reversed: true },
        rest_gripper,
    }
}

fn build_loop(p: &LoopParams, scenario: &Scenario) -> Built {
    let n = p.nodes;
    let radius = p.circumference_m / (2.0 * PI);
    let centre = v3(p.center_m);
    let theta0 = 2.0 * PI / n as f64;
    let positions: Vec<Vector3<f64>> = (0..n)
        .map(|i| {
            let a = -0.5 * PI + theta0 * i as f64;
            centre + Vector3::new(radius * a.cos(), 0.0, radius * a.sin())
        })
        .collect();
    let top = n / 2;
    let rest_gripper = positions[top];
    let mut roles = vec![Role::Free; n];
    for i in [n - 1, 0, 1] {
        roles[i] = Role::Fixed;
    }
    for i in [top - 1, top, top + 1] {
        roles[i] = Role::Held(positions[i] - rest_gripper);
    }
    let chord = |k: usize| 2.0 * radius * (k as f64 * PI / n as f64).sin();
    let l0 = chord(1);
    let mut springs = Vec::with_capacity(2 * n);
    // The rest shape is curved, so bending is carried by chord springs that are
    // invariant to rigid motions: (i, i+2) with k = 4·EI/(l0³·θ0²), which gives
    // EI for in-plane bending of the rest circle to leading order, and weaker
    // (i, i+3) chords. Distance springs have no first-order stiffness against
    // bending out of the rest plane, so that part is a quadratic term on the
    // out-of-plane component of the discrete curvature (Bend with an axis),
    // with the same EI/l0³ coefficient as the cable.
    let k_bend = 4.0 * p.bending_stiffness_nm2 / (l0.powi(3) * theta0 * theta0);
    for i in 0..n {
        springs.push(Spring { a: i, b: (i + 1) % n, rest_m: l0, stiffness_npm: p.stretch_stiffness_n / l0 });
        springs.push(Spring { a: i, b: (i + 2) % n, rest_m: chord(2), stiffness_npm: k_bend });
    }
    let plane_normal = Vector3::y();
    let bends = (0..n)
        .map(|i| Bend {
            a: (i + n - 1) % n,
            b: i,
            c: (i + 1) % n,
            coeff_npm: p.bending_stiffness_nm2 / l0.powi(3),
            axis: Some(plane_normal),
        })
        .collect();
    let masses = vec![p.mass_per_length_kgpm * l0; n];
    // Interleaved order 0, 1, n−1, 2, n−2, … keeps ring neighbours close in dof
    // index, so the cyclic Hessian is banded.
    let mut order = vec![0usize];
    for k in 1..=n / 2 {
        order.push(k);
        if n - k != k {
            order.push(n - k);
        }
    }
    let body = Body::new(
        positions, roles, springs, bends, &masses, scenario.gravity_mps2, &order, &scenario.solver,
    );
    Built {
        body,
        geometry: Geometry::Tube { nodes: n, radius_m: p.radius_m, closed: true, start: top, reversed: false },
        rest_gripper,
    }
}

fn build_sheet(p: &SheetParams, scenario: &Scenario) -> Built {
    let (rows, cols) = (p.rows, p.cols);
    let hx = p.size_m[0] / (rows - 1) as f64;
    let hy = p.size_m[1] / (cols - 1) as f64;
    let edge = v3(p.fixed_edge_center_m);
    let idx = |i: usize, j: usize| i * cols + j;
    let mut positions = Vec::with_capacity(rows * cols);
    for i in 0..rows {
        for j in 0..cols {
            positions.push(edge + Vector3::new(i as f64 * hx, (j as f64 - 0.5 * (cols - 1) as f64) * hy, 0.0));
        }
    }
    let rest_gripper = match p.grasp {
        SheetGrasp::Corner => positions[idx(rows - 1, 0)],
        SheetGrasp::FarEdge => edge + Vector3::new((rows - 1) as f64 * hx, 0.0, 0.0),
    };
    let mut roles = vec![Role::Free; rows * cols];
    for i in 0..2 {
        for j in 0..cols {
            roles[idx(i, j)] = Role::Fixed;
        }
    }
    let held_cols = match p.grasp {
        SheetGrasp::Corner => 0..2.min(cols),
        SheetGrasp::FarEdge => 0..cols,
    };
    for i in rows - 2..rows {
        for j in held_cols.clone() {
            roles[idx(i, j)] = Role::Held(positions[idx(i, j)] - rest_gripper);
        }
    }
    // A strip of width h_y strained by ε carries E·t·ε·h_y, hence k = E·t·h_y/h_x.
    let y = p.membrane_stiffness_npm;
    let diag = (hx * hx + hy * hy).sqrt();
    let mut springs = Vec::new();
    for i in 0..rows {
        for j in 0..cols {
            if i + 1 < rows {
                springs.push(Spring { a: idx(i, j), b: idx(i + 1, j), rest_m: hx, stiffness_npm: y * hy / hx });
            }
            if j + 1 < cols {
                springs.push(Spring { a: idx(i, j), b: idx(i, j + 1), rest_m: hy, stiffness_npm: y * hx / hy });
            }
            if i + 1 < rows && j + 1 < cols {
                springs.push(Spring { a: idx(i, j), b: idx(i + 1, j + 1), rest_m: diag, stiffness_npm: 0.5 * y });
                springs.push(Spring { a: idx(i + 1, j), b: idx(i, j + 1), rest_m: diag, stiffness_npm: 0.5 * y });
            }
        }
    }
    // Plate bending D/2·(w_xx² + w_yy²) per area h_x·h_y, with w_xx ≈ b/h_x².
    let coeff_x = p.bending_stiffness_nm * hy / hx.powi(3);
    let coeff_y = p.bending_stiffness_nm * hx / hy.powi(3);
    let mut bends = Vec::new();
    for i in 0..rows {
        for j in 0..cols {
            if i >= 1 && i + 1 < rows {
                bends.push(Bend { a: idx(i - 1, j), b: idx(i, j), c: idx(i + 1, j), coeff_npm: coeff_x, axis: None });
            }
            if j >= 1 && j + 1 < cols {
                bends.push(Bend { a: idx(i, j - 1), b: idx(i, j), c: idx(i, j + 1), coeff_npm: coeff_y, axis: None });
            }
        }
    }
    let mut masses = Vec::with_capacity(rows * cols);
    for i in 0..rows {
        for j in 0..cols {
            let wi = if i == 0 || i == rows - 1 { 0.5 } else { 1.0 };
            let wj = if j == 0 || j == cols - 1 { 0.5 } else { 1.0 };
            masses.push(p.areal_density_kgpm2 * hx * hy * wi * wj);
        }
    }
    // Number along the shorter side so that the band is as narrow as possible.
    let order: Vec<usize> = if cols <= rows {
        (0..rows * cols).collect()
    } else {
        (0..cols).flat_map(|j| (0..rows).map(move |i| idx(i, j))).collect()
    };
    let body = Body::new(
        positions, roles, springs, bends, &masses, scenario.gravity_mps2, &order, &scenario.solver,
    );
    Built { body, geometry: Geometry::Grid { rows, cols }, rest_gripper }
}

fn build_plate(p: &PlateParams, scenario: &Scenario) -> Built {
    let (rows, cols) = (p.rows, p.cols);
    let rest_gripper = v3(scenario.gripper.initial_position_m);
    let mut positions = Vec::with_capacity(rows * cols);
    let mut roles = Vec::with_capacity(rows * cols);
    for i in 0..rows {
        for j in 0..cols {
            let offset = Vector3::new(
                (j as f64 / (cols - 1) as f64 - 0.5) * p.size_m[0],
                0.0,
                -p.grip_offset_m - i as f64 / (rows - 1) as f64 * p.size_m[1],
            );
            positions.push(rest_gripper + offset);
            roles.push(Role::Held(offset));
        }
    }
    let masses = vec![0.0; rows * cols];
    let order: Vec<usize> = (0..rows * cols).collect();
    let body = Body::new(
        positions, roles, Vec::new(), Vec::new(), &masses, scenario.gravity_mps2, &order, &scenario.solver,
    );
    Built { body, geometry: Geometry::Grid { rows, cols }, rest_gripper }
}
