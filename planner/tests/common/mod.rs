//! Synthetic plants shared by the integration tests.
#![allow(dead_code, non_snake_case)]

use nalgebra::{DVector, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use shapeservo_planner::Jacobian;

pub fn rng(seed: u64) -> ChaCha8Rng {
    ChaCha8Rng::seed_from_u64(seed)
}

/// A p×3 Jacobian with entries uniform in [-1, 1] plus a diagonal boost,
/// so that it is comfortably full rank.
pub fn random_jacobian(rng: &mut ChaCha8Rng, p: usize) -> Jacobian {
    Jacobian::from_fn(p, |i, j| {
        rng.random_range(-1.0..1.0) + if i % 3 == j { 1.0 } else { 0.0 }
    })
}

pub fn random_step(rng: &mut ChaCha8Rng, max_m: f64) -> Vector3<f64> {
    Vector3::new(
        rng.random_range(-max_m..max_m),
        rng.random_range(-max_m..max_m),
        rng.random_range(-max_m..max_m),
    )
}

/// s = s0 + J (r − r0).
#[derive(Debug, Clone)]
pub struct LinearPlant {
    pub s0: DVector<f64>,
    pub J: Jacobian,
    pub r0: Vector3<f64>,
}

impl LinearPlant {
    pub fn features(&self, r: &Vector3<f64>) -> DVector<f64> {
        &self.s0 + &self.J * (r - self.r0)
    }
}

/// A smooth nonlinear map s = f(r): with x = (r − r0)/L,
/// f_i = L·(a_i·x + 0.4·sin(b_i·x + φ_i)) + c_i, so ∂f/∂r = a_i + 0.4 cos(·) b_i.
#[derive(Debug, Clone)]
pub struct NonlinearPlant {
    pub a: Vec<Vector3<f64>>,
    pub b: Vec<Vector3<f64>>,
    pub phase: Vec<f64>,
    pub offset: Vec<f64>,
    pub r0: Vector3<f64>,
    pub length_m: f64,
}

impl NonlinearPlant {
    pub fn new(rng: &mut ChaCha8Rng, p: usize) -> Self {
        let mut a = Vec::new();
        let mut b = Vec::new();
        let mut phase = Vec::new();
        let mut offset = Vec::new();
        for i in 0..p {
            let mut ai = random_step(rng, 1.0);
            ai[i % 3] += 1.0;
            a.push(ai);
            b.push(random_step(rng, 1.0));
            phase.push(rng.random_range(0.0..std::f64::consts::TAU));
            offset.push(rng.random_range(-0.1..0.1));
        }
        Self {
            a,
            b,
            phase,
            offset,
            r0: Vector3::new(0.45, 0.0, 0.3),
            length_m: 0.1,
        }
    }

    pub fn features(&self, r: &Vector3<f64>) -> DVector<f64> {
        let x = (r - self.r0) / self.length_m;
        DVector::from_fn(self.a.len(), |i, _| {
            self.length_m * (self.a[i].dot(&x) + 0.4 * (self.b[i].dot(&x) + self.phase[i]).sin())
                + self.offset[i]
        })
    }

    pub fn jacobian(&self, r: &Vector3<f64>) -> Jacobian {
        let x = (r - self.r0) / self.length_m;
        Jacobian::from_fn(self.a.len(), |i, j| {
            self.a[i][j] + 0.4 * (self.b[i].dot(&x) + self.phase[i]).cos() * self.b[i][j]
        })
    }
}
