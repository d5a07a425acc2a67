//! Training samples (c_k, r_k, u_k, c_{k+1}), the 80/20 split, normalisation
//! statistics and the multi-resolution input tensors of §IV-A.

use nalgebra::Point3;
use serde::{Deserialize, Serialize};
use tch::{Device, Kind, Tensor};

use crate::config::{Normalisation, ResidualBase, SpnConfig};
use crate::error::{PredictorError, Result};
use crate::eval::{AffineModel, LinearJacobian};

/// What the SPN needs to predict one step: c̄_k, r_k and u_k.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PredictInput {
    /// c̄_k: the N ordered object points (camera frame, m).
    pub c_k: Vec<[f64; 3]>,
    /// r_k: the gripper position (m).
    pub r_k: [f64; 3],
    /// u_k: the commanded velocity (m/s).
    pub u_k: [f64; 3],
}

/// One training transition.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Sample {
    pub input: PredictInput,
    /// c̄_{k+1}: the shape one control period later.
    pub c_next: Vec<[f64; 3]>,
}

impl Sample {
    /// A transition from its shapes c̄_k and c̄_{k+1}, the gripper position r_k and the
    /// command u_k (e.g. the fields of the simulator's `BabbleSample`).
    pub fn from_points(c_k: &[Point3<f64>], r_k: &Point3<f64>, u_k: &nalgebra::Vector3<f64>, c_next: &[Point3<f64>]) -> Self {
        let p = |v: &Point3<f64>| [v.x, v.y, v.z];
        Sample {
            input: PredictInput { c_k: c_k.iter().map(p).collect(), r_k: p(r_k), u_k: [u_k.x, u_k.y, u_k.z] },
            c_next: c_next.iter().map(p).collect(),
        }
    }
}

fn finite3(p: &[f64; 3]) -> bool {
    p.iter().all(|v| v.is_finite())
}

impl PredictInput {
    /// Checks the point count and that every value is finite.
    pub fn validate(&self, n_points: usize) -> Result<()> {
        if self.c_k.len() != n_points {
            return Err(PredictorError::InvalidInput(format!(
                "c_k has {} points, the model expects {n_points}",
                self.c_k.len()
            )));
        }
        if !self.c_k.iter().all(finite3) || !finite3(&self.r_k) || !finite3(&self.u_k) {
            return Err(PredictorError::InvalidInput("non-finite value in c_k, r_k or u_k".into()));
        }
        Ok(())
    }
}

impl Sample {
    /// Checks the input and c_{k+1}.
    pub fn validate(&self, n_points: usize) -> Result<()> {
        self.input.validate(n_points)?;
        if self.c_next.len() != n_points || !self.c_next.iter().all(finite3) {
            return Err(PredictorError::InvalidInput(format!(
                "c_next must be {n_points} finite points, got {}",
                self.c_next.len()
            )));
        }
        Ok(())
    }
}

/// Splits `samples` into (train, validation) with `validation_fraction` of them,
/// chosen by a seeded shuffle so that both cover the whole babbling run.
pub fn split(samples: &[Sample], validation_fraction: f64, seed: u64) -> Result<(Vec<Sample>, Vec<Sample>)> {
    let n_val = validation_count(samples.len(), validation_fraction)?;
    let order = shuffled(samples.len(), seed);
    let val = order[..n_val].iter().map(|&i| samples[i].clone()).collect();
    let train = order[n_val..].iter().map(|&i| samples[i].clone()).collect();
    Ok((train, val))
}

/// Splits `samples` as [`split`] does, but by runs of `run_len` consecutive samples, so
/// that a rollout over consecutive transitions lies within one side. Each side keeps the
/// samples' order.
pub fn split_in_runs(
    samples: &[Sample],
    validation_fraction: f64,
    seed: u64,
    run_len: usize,
) -> Result<(Vec<Sample>, Vec<Sample>)> {
    let n_val = validation_count(samples.len(), validation_fraction)?;
    let run_len = run_len.max(1);
    let runs = samples.len().div_ceil(run_len);
    let mut validation = vec![false; runs];
    let mut taken = 0;
    for run in shuffled(runs, seed) {
        if taken >= n_val {
            break;
        }
        validation[run] = true;
        taken += run_len.min(samples.len() - run * run_len);
    }
    let (mut train, mut val) = (Vec::new(), Vec::new());
    for (i, s) in samples.iter().enumerate() {
        if validation[i / run_len] { val.push(s.clone()) } else { train.push(s.clone()) }
    }
    if train.is_empty() {
        return Err(PredictorError::InvalidDataset(format!(
            "{} samples in runs of {run_len} leave none to train on",
            samples.len()
        )));
    }
    Ok((train, val))
}

fn validation_count(len: usize, validation_fraction: f64) -> Result<usize> {
    if !(validation_fraction > 0.0 && validation_fraction < 1.0) {
        return Err(PredictorError::InvalidConfig(format!(
            "validation_fraction must be in (0, 1), got {validation_fraction}"
        )));
    }
    let n_val = ((len as f64) * validation_fraction).round() as usize;
    if n_val == 0 || n_val >= len {
        return Err(PredictorError::InvalidDataset(format!(
            "{len} samples cannot be split {validation_fraction} for validation"
        )));
    }
    Ok(n_val)
}

/// 0..n in an order shuffled by Fisher–Yates with SplitMix64: deterministic for a seed,
/// no rand dependency.
fn shuffled(n: usize, seed: u64) -> Vec<usize> {
    let mut order: Vec<usize> = (0..n).collect();
    let mut state = seed;
    for i in (1..order.len()).rev() {
        state = state.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = state;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^= z >> 31;
        let j = (z % (i as u64 + 1)) as usize;
        order.swap(i, j);
    }
    order
}

/// The indices i from which `steps` transitions follow one another in `samples`: for
/// every j < steps − 1, sample i + j + 1 starts from the shape sample i + j ends at (as
/// consecutive transitions of one babbling run do). With one step, every index.
pub fn rollout_starts(samples: &[Sample], steps: usize) -> Vec<usize> {
    let steps = steps.max(1);
    // chained[i]: sample i + 1 continues sample i.
    let chained: Vec<bool> = samples.windows(2).map(|w| w[1].input.c_k == w[0].c_next).collect();
    // run[i]: how many samples from i on follow one another (at least 1).
    let mut run = vec![1usize; samples.len()];
    for i in (0..samples.len().saturating_sub(1)).rev() {
        if chained[i] {
            run[i] = run[i + 1] + 1;
        }
    }
    (0..samples.len()).filter(|&i| run[i] >= steps).collect()
}

fn mean_std(values: impl Iterator<Item = f64> + Clone) -> (f64, f64) {
    let n = values.clone().count().max(1) as f64;
    let mean = values.clone().sum::<f64>() / n;
    let var = values.map(|v| (v - mean) * (v - mean)).sum::<f64>() / n;
    (mean, var.sqrt())
}

/// A scale that is never zero: constant channels (e.g. a fixed axis) keep scale 1.
fn safe_scale(std: f64) -> f64 {
    if std.is_finite() && std > 1e-12 { std } else { 1.0 }
}

/// What a residual output is added to: c̄_k, c̄_k + J_c·u_k for a linear base, or the
/// affine model's prediction for an affine one.
#[derive(Clone, Copy, Debug)]
pub enum Base<'a> {
    Shape,
    Linear(&'a LinearJacobian),
    Affine(&'a AffineModel),
}

/// The fitted model a package's base needs, owned: none, J_c or the affine model.
#[derive(Clone, Debug, Default)]
pub enum StoredBase {
    #[default]
    None,
    Linear(LinearJacobian),
    Affine(AffineModel),
}

impl<'a> Base<'a> {
    /// The base of `config` with the fitted model it needs; errors without that model, or
    /// with one for another N.
    pub fn of(config: &SpnConfig, stored: &'a StoredBase) -> Result<Self> {
        let check = |n: usize, what: &str| {
            if n == config.n_points {
                Ok(())
            } else {
                Err(PredictorError::Incompatible(format!("{what} maps onto {n} points, the model has {}", config.n_points)))
            }
        };
        match (config.base, stored) {
            (ResidualBase::Shape, _) => Ok(Base::Shape),
            (ResidualBase::Linear, StoredBase::Linear(jc)) => check(jc.n_points(), "J_c").map(|()| Base::Linear(jc)),
            (ResidualBase::Affine, StoredBase::Affine(a)) => check(a.n_points(), "the affine model").map(|()| Base::Affine(a)),
            (ResidualBase::Linear, _) => Err(PredictorError::InvalidConfig("a model on the linear base needs its J_c".into())),
            (ResidualBase::Affine, _) => {
                Err(PredictorError::InvalidConfig("a model on the affine base needs its affine model".into()))
            }
        }
    }

    /// c̄_k itself: the paper's residual, and what the "no change" predictor says.
    pub fn shape() -> Self {
        Base::Shape
    }

    /// The shape the residual is added to, for one input.
    pub fn of_input(&self, input: &PredictInput) -> Vec<[f64; 3]> {
        match self {
            Base::Shape => input.c_k.clone(),
            Base::Linear(jc) => jc.predict(input),
            Base::Affine(a) => a.predict(input),
        }
    }
}

/// Fits the normalisation on the training split (identity when `config.normalise` is off).
/// σ_Δ is the RMS of what the network must learn: c̄_{k+1} − base.
pub fn fit_normalisation(train: &[Sample], config: &SpnConfig, base: Base<'_>) -> Result<Normalisation> {
    if !config.normalise {
        return Ok(Normalisation::identity());
    }
    if train.is_empty() {
        return Err(PredictorError::InvalidDataset("no training samples".into()));
    }
    let mut c_mean = [0.0; 3];
    let mut r_mean = [0.0; 3];
    let mut r_scale = [1.0; 3];
    let mut u_scale = [1.0; 3];
    for a in 0..3 {
        c_mean[a] = mean_std(train.iter().flat_map(|s| s.input.c_k.iter().map(move |p| p[a]))).0;
        let (rm, rs) = mean_std(train.iter().map(|s| s.input.r_k[a]));
        r_mean[a] = rm;
        r_scale[a] = safe_scale(rs);
        // u is a velocity around zero: scale it by its RMS, keep zero at zero.
        let n = train.len() as f64;
        u_scale[a] = safe_scale((train.iter().map(|s| s.input.u_k[a].powi(2)).sum::<f64>() / n).sqrt());
    }
    let c_var = train
        .iter()
        .flat_map(|s| s.input.c_k.iter())
        .map(|p| (0..3).map(|a| (p[a] - c_mean[a]).powi(2)).sum::<f64>() / 3.0)
        .sum::<f64>()
        / (train.len() * config.n_points) as f64;
    let delta_rms = (train
        .iter()
        .flat_map(|s| base.of_input(&s.input).into_iter().zip(&s.c_next))
        .map(|(a, b)| (0..3).map(|i| (b[i] - a[i]).powi(2)).sum::<f64>() / 3.0)
        .sum::<f64>()
        / (train.len() * config.n_points) as f64)
        .sqrt();
    let norm = Normalisation {
        c_mean,
        c_scale: safe_scale(c_var.sqrt()),
        r_mean,
        r_scale,
        u_scale,
        delta_scale: safe_scale(delta_rms),
    };
    norm.validate()?;
    Ok(norm)
}

/// Farthest-point-sampling order of the first N/δ points, from the shape crate.
/// T^mid is its first N/δ entries and T^low its first N/δ², because greedy FPS
/// from the same start point is prefix-consistent (§IV-A).
pub fn fps_order(c_k: &[[f64; 3]], config: &SpnConfig) -> Result<Vec<usize>> {
    let points: Vec<Point3<f64>> = c_k.iter().map(|p| Point3::new(p[0], p[1], p[2])).collect();
    shapeservo_shape::farthest_point_sampling(&points, config.n_mid())
        .map_err(|e| PredictorError::Sampling(e.to_string()))
}

/// The three network inputs, each B×9×L (channels T, Λ, Σ; L = N, N/δ, N/δ²).
#[derive(Debug)]
pub struct NetInputs {
    pub high: Tensor,
    pub mid: Tensor,
    pub low: Tensor,
    /// The normalised T^high as B×N×3, for residual prediction and the discriminator.
    pub t_high: Tensor,
    /// Where T^mid takes each of its columns from in T^high, per batch entry (B·N/δ
    /// indices, row-major): the farthest-point order the inputs were built with.
    pub mid_order: Vec<i64>,
}

/// Builds T, Λ = 1⊗r_kᵀ and Σ = 1⊗u_kᵀ at three resolutions (§IV-A), normalised.
pub fn build_inputs(
    inputs: &[&PredictInput],
    config: &SpnConfig,
    norm: &Normalisation,
    device: Device,
) -> Result<NetInputs> {
    let n = config.n_points;
    let (n_mid, n_low) = (config.n_mid(), config.n_low());
    let b = inputs.len();
    if b == 0 {
        return Err(PredictorError::InvalidInput("empty batch".into()));
    }
    let mut high = vec![0f32; b * 9 * n];
    let mut mid = vec![0f32; b * 9 * n_mid];
    let mut low = vec![0f32; b * 9 * n_low];
    let mut t_high = vec![0f32; b * n * 3];
    let mut mid_order = Vec::with_capacity(b * n_mid);
    for (s, inp) in inputs.iter().enumerate() {
        inp.validate(n)?;
        let order = fps_order(&inp.c_k, config)?;
        let mut row = [0f32; 9];
        let mut fill = |buf: &mut [f32], len: usize, col: usize, point: &[f64; 3]| {
            for a in 0..3 {
                row[a] = ((point[a] - norm.c_mean[a]) / norm.c_scale) as f32;
                row[3 + a] = ((inp.r_k[a] - norm.r_mean[a]) / norm.r_scale[a]) as f32;
                row[6 + a] = (inp.u_k[a] / norm.u_scale[a]) as f32;
            }
            for (ch, v) in row.iter().enumerate() {
                buf[(s * 9 + ch) * len + col] = *v;
            }
        };
        for (j, p) in inp.c_k.iter().enumerate() {
            fill(&mut high, n, j, p);
            for a in 0..3 {
                t_high[(s * n + j) * 3 + a] = ((p[a] - norm.c_mean[a]) / norm.c_scale) as f32;
            }
        }
        for (j, &i) in order.iter().take(n_mid).enumerate() {
            fill(&mut mid, n_mid, j, &inp.c_k[i]);
            mid_order.push(i as i64);
        }
        for (j, &i) in order.iter().take(n_low).enumerate() {
            fill(&mut low, n_low, j, &inp.c_k[i]);
        }
    }
    let (b, n, n_mid, n_low) = (b as i64, n as i64, n_mid as i64, n_low as i64);
    let t = |data: &[f32], shape: &[i64]| -> Result<Tensor> {
        Ok(Tensor::f_from_slice(data)?.f_view(shape)?.f_to_device(device)?)
    };
    Ok(NetInputs {
        high: t(&high, &[b, 9, n])?,
        mid: t(&mid, &[b, 9, n_mid])?,
        low: t(&low, &[b, 9, n_low])?,
        t_high: t(&t_high, &[b, n, 3])?,
        mid_order,
    })
}

/// The training target in the network's output space M (B×N×3), eq. (57).
pub fn build_targets(
    samples: &[&Sample],
    config: &SpnConfig,
    norm: &Normalisation,
    base: Base<'_>,
    device: Device,
) -> Result<Tensor> {
    let n = config.n_points;
    let mut out = vec![0f32; samples.len() * n * 3];
    for (s, sample) in samples.iter().enumerate() {
        sample.validate(n)?;
        let b = if config.residual { base.of_input(&sample.input) } else { Vec::new() };
        for j in 0..n {
            for a in 0..3 {
                let v = if config.residual {
                    (sample.c_next[j][a] - b[j][a]) / norm.delta_scale
                } else {
                    (sample.c_next[j][a] - norm.c_mean[a]) / norm.c_scale
                };
                out[(s * n + j) * 3 + a] = v as f32;
            }
        }
    }
    Ok(Tensor::f_from_slice(&out)?
        .f_view([samples.len() as i64, n as i64, 3])?
        .f_to_device(device)?
        .f_to_kind(Kind::Float)?)
}

/// Maps the network output M back to points in metres (inverse of [`build_targets`]).
pub fn decode_outputs(
    m: &Tensor,
    inputs: &[&PredictInput],
    config: &SpnConfig,
    norm: &Normalisation,
    base: Base<'_>,
) -> Result<Vec<Vec<[f64; 3]>>> {
    let n = config.n_points;
    let flat: Vec<f32> = Vec::<f32>::try_from(m.f_to_device(Device::Cpu)?.f_contiguous()?.f_view([-1])?)?;
    if flat.len() != inputs.len() * n * 3 {
        return Err(PredictorError::InvalidInput(format!(
            "network output has {} values, expected {}",
            flat.len(),
            inputs.len() * n * 3
        )));
    }
    let mut out = Vec::with_capacity(inputs.len());
    for (s, inp) in inputs.iter().enumerate() {
        let mut shape = Vec::with_capacity(n);
        let b = if config.residual { base.of_input(inp) } else { Vec::new() };
        for j in 0..n {
            let mut p = [0.0; 3];
            for a in 0..3 {
                let v = f64::from(flat[(s * n + j) * 3 + a]);
                p[a] = if config.residual {
                    b[j][a] + norm.delta_scale * v
                } else {
                    norm.c_mean[a] + norm.c_scale * v
                };
            }
            if !finite3(&p) {
                return Err(PredictorError::NonFinite(format!("point {j} of batch entry {s}")));
            }
            shape.push(p);
        }
        out.push(shape);
    }
    Ok(out)
}

/// Mean Euclidean distance between corresponding points, m.
pub fn mean_point_error(a: &[[f64; 3]], b: &[[f64; 3]]) -> f64 {
    let n = a.len().min(b.len()).max(1) as f64;
    a.iter().zip(b).map(|(p, q)| distance(p, q)).sum::<f64>() / n
}

fn distance(p: &[f64; 3], q: &[f64; 3]) -> f64 {
    ((p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2) + (p[2] - q[2]).powi(2)).sqrt()
}

/// How far a shape's last point lies from its first, in mean spacings of consecutive
/// points: about 1 for a closed contour, far more for an open centerline.
fn closing_gap_in_spacings(points: &[[f64; 3]]) -> Option<f64> {
    let (first, last) = (points.first()?, points.last()?);
    let spacing = points.windows(2).map(|w| distance(&w[0], &w[1])).sum::<f64>() / (points.len() - 1).max(1) as f64;
    (spacing > 0.0).then(|| distance(last, first) / spacing)
}

/// Checks that every sample's shapes are of the object kind a model is trained for: a
/// `contour` (`loop`) is closed (its last point within 2 spacings of its first), a
/// `centerline` (`cable`) is open (farther than that). Other kinds (`surface`, `sheet`)
/// are told apart by N alone. The error names the first sample that does not fit.
pub fn check_object_kind(samples: &[Sample], kind: &str) -> Result<()> {
    const CLOSED_WITHIN: f64 = 2.0;
    let closed = match kind {
        "contour" | "loop" => true,
        "centerline" | "cable" => false,
        _ => return Ok(()),
    };
    for (i, s) in samples.iter().enumerate() {
        for (name, shape) in [("c_k", &s.input.c_k), ("c_next", &s.c_next)] {
            let Some(gap) = closing_gap_in_spacings(shape) else { continue };
            if (gap <= CLOSED_WITHIN) != closed {
                return Err(PredictorError::InvalidDataset(format!(
                    "sample {i}: its {name} is {} (last point {gap:.1} spacings from the first), but a {kind} is {}: \
                     is this a recording of another object?",
                    if closed { "open" } else { "closed" },
                    if closed { "closed" } else { "open" },
                )));
            }
        }
    }
    Ok(())
}
