//! Training of the SPN (§IV, §VII-E): 80/20 split, Adam, alternating discriminator
//! and generator steps on L = ζ_mre·L_mre + ζ_adv·L_adv (eq. (59)), early stopping.

use std::time::Instant;

use indicatif::{ProgressBar, ProgressStyle};
use tch::nn::{self, OptimizerConfig};
use tch::{Device, Kind, Reduction, Tensor};

use crate::config::{ResidualBase, SpnConfig, INPUT_CHANNELS};
use crate::dataset::{
    build_inputs, build_targets, fit_normalisation, mean_point_error, rollout_starts, split,
    split_in_runs, Base, PredictInput, Sample, StoredBase,
};
use crate::eval::{AffineModel, LinearJacobian};
use crate::error::{PredictorError, Result};
use crate::model::{Discriminator, SpnNet, BATCH_NORM_MOMENTUM};
use crate::package::{encode_weights, Canary, ModelPackage, PackageMetadata, TrainingSummary, FORMAT_VERSION};
use crate::predictor::Predictor;

/// Training settings; the defaults are §VII-E's (Adam, batch 500, lr 1e-4).
#[derive(Clone, Debug)]
pub struct TrainOptions {
    pub max_epochs: usize,
    pub batch_size: usize,
    pub learning_rate: f64,
    /// ζ_mre of eq. (59); ζ_adv = 1 − ζ_mre. 1.0 turns the discriminator off.
    pub zeta_mre: f64,
    /// Stop after this many epochs without a better validation loss.
    pub patience: usize,
    pub seed: u64,
    pub validation_fraction: f64,
    /// Stop (keeping the best epoch) once this much wall time has passed.
    pub max_seconds: Option<f64>,
    /// Halve the learning rate after this many epochs without a better validation loss
    /// (a plateau schedule); `None` keeps it fixed.
    pub plateau_epochs: Option<usize>,
    /// Lower the learning rate batch by batch along a half cosine, from `learning_rate` at
    /// the first batch to nothing after `max_epochs` epochs (with a plateau schedule, of
    /// the rate that schedule has reached). A training that runs every epoch then ends at
    /// a small step, where a fixed one keeps its last epoch as noisy as its first.
    pub cosine_decay: bool,
    /// Before each epoch's validation, re-estimate the batch-norm running statistics over
    /// the training split (in the network's training mode, without a step), so that the
    /// validation loss, the epoch it keeps and the package all use them. Without it they are
    /// what the training's own steps left: with a rollout loss, the last few batches' mix of
    /// recorded and predicted shapes.
    pub recalibrate_batch_norm: bool,
    /// Steps of the loss. 1 is eq. (57): the error of one-step predictions. H > 1 feeds
    /// each prediction back as the next step's shape, along H consecutive transitions
    /// (the next step's own r and u), and averages eq. (57)'s error over the H steps, so
    /// that training sees, and corrects, the drift of a rollout. The split is then by
    /// runs of consecutive transitions, and the validation loss is the same rollout's.
    pub rollout_steps: usize,
    pub progress: bool,
    pub device: Device,
}

impl Default for TrainOptions {
    fn default() -> Self {
        Self {
            max_epochs: 200,
            batch_size: 500,
            learning_rate: 1e-4,
            zeta_mre: 0.95,
            patience: 10,
            seed: 0,
            validation_fraction: 0.2,
            max_seconds: None,
            plateau_epochs: None,
            cosine_decay: false,
            recalibrate_batch_norm: false,
            rollout_steps: 1,
            progress: false,
            device: crate::default_device(),
        }
    }
}

impl TrainOptions {
    fn validate(&self) -> Result<()> {
        if self.max_epochs == 0 || self.batch_size < 2 {
            return Err(PredictorError::InvalidConfig("need max_epochs ≥ 1 and batch_size ≥ 2".into()));
        }
        if !(self.learning_rate.is_finite() && self.learning_rate > 0.0) {
            return Err(PredictorError::InvalidConfig(format!("learning rate {}", self.learning_rate)));
        }
        if !(1..=MAX_ROLLOUT_STEPS).contains(&self.rollout_steps) {
            return Err(PredictorError::InvalidConfig(format!(
                "rollout_steps {} must be in 1..={MAX_ROLLOUT_STEPS}",
                self.rollout_steps
            )));
        }
        if !(0.0..=1.0).contains(&self.zeta_mre) || self.zeta_mre == 0.0 {
            return Err(PredictorError::InvalidConfig(format!("zeta_mre {} must be in (0, 1]", self.zeta_mre)));
        }
        Ok(())
    }
}

/// The longest rollout loss [`TrainOptions::rollout_steps`] takes.
pub const MAX_ROLLOUT_STEPS: usize = 50;

/// The share of the learning rate a half-cosine decay keeps after `progress` (0..1) of the
/// training: 1 at the start, 0 at the end.
fn cosine_factor(progress: f64) -> f64 {
    0.5 * (1.0 + (std::f64::consts::PI * progress.clamp(0.0, 1.0)).cos())
}

/// eq. (57): ‖ĉ_{k+1} − c̄_{k+1}‖ per sample, averaged over the batch. The small
/// epsilon keeps the gradient of the norm finite at a perfect prediction.
fn mre_loss(m: &Tensor, target: &Tensor) -> Tensor {
    ((m - target).square().sum_dim_intlist([1i64, 2].as_slice(), false, Kind::Float) + 1e-12)
        .sqrt()
        .mean(Kind::Float)
}

/// The shape the discriminator judges, in normalised c-space (B×N×3).
fn as_shape(m: &Tensor, t_base: &Tensor, config: &SpnConfig, residual_gain: f64) -> Tensor {
    if config.residual { t_base + m * residual_gain } else { m.shallow_clone() }
}

/// The loss of `steps` steps from the samples `idx` of `s`, eq. (57) at each step and
/// averaged over them, with the first step's output M (for the discriminator). Step 1 is
/// the network on the recorded c̄_k; each later step runs it on the shape the step before
/// predicted, with its own transition's r and u, T^mid and T^low drawn from that shape in
/// the farthest-point order of the recorded c̄ (the prediction is near it).
fn rollout_loss(net: &SpnNet, s: &Split, idx: &Tensor, steps: usize, gain: f64, train: bool) -> (Tensor, Tensor) {
    let m = net.forward_t(&s.high.index_select(0, idx), &s.mid.index_select(0, idx), &s.low.index_select(0, idx), train);
    let mut loss = mre_loss(&m, &s.target.index_select(0, idx));
    if steps == 1 {
        return (loss, m);
    }
    let n_low = s.low.size()[2];
    let mut shape = s.t_base.index_select(0, idx) + &m * gain;
    for step in 1..steps as i64 {
        let at = idx + step;
        // Λ and Σ, channels 3..9, of the transition this step makes.
        let context = s.high.index_select(0, &at).narrow(1, 3, 6);
        let high = Tensor::cat(&[shape.transpose(1, 2), context], 1);
        let order = s.order.index_select(0, &at).unsqueeze(1).expand([-1, INPUT_CHANNELS, -1], false);
        let mid = high.gather(2, &order, false);
        let low = mid.narrow(2, 0, n_low);
        let m_step = net.forward_t(&high, &mid, &low, train);
        shape = shape + s.base_step.index_select(0, &at) + m_step * gain;
        loss = &loss + mre_loss(&(&shape / gain), &(s.c_next.index_select(0, &at) / gain));
    }
    (loss / steps as f64, m)
}

struct Split {
    high: Tensor,
    mid: Tensor,
    low: Tensor,
    /// The residual's base shape, normalised like T (B×N×3).
    t_base: Tensor,
    target: Tensor,
    len: i64,
    /// What the base adds to c̄_k, normalised like T (B×N×3): zero for the paper's base,
    /// J_c·u_k / c_scale for the linear one. A rollout adds it to its own shape.
    base_step: Tensor,
    /// c̄_{k+1}, normalised like T (B×N×3).
    c_next: Tensor,
    /// The farthest-point order of each c̄_k (B×N/δ): where T^mid and T^low take their
    /// points from T^high. A rollout samples its own shape in that order.
    order: Tensor,
    /// The samples a rollout of the loss's steps starts from.
    starts: Tensor,
}

fn prepare(
    samples: &[Sample],
    config: &SpnConfig,
    norm: &crate::config::Normalisation,
    base: Base<'_>,
    device: Device,
    steps: usize,
    residual_gain: f64,
) -> Result<Split> {
    let inputs: Vec<&PredictInput> = samples.iter().map(|s| &s.input).collect();
    let refs: Vec<&Sample> = samples.iter().collect();
    let x = build_inputs(&inputs, config, norm, device)?;
    let t_base = match config.base {
        ResidualBase::Shape => x.t_high.shallow_clone(),
        ResidualBase::Linear | ResidualBase::Affine => {
            let n = config.n_points;
            let mut flat = Vec::with_capacity(samples.len() * n * 3);
            for s in samples {
                for p in base.of_input(&s.input) {
                    flat.extend((0..3).map(|a| ((p[a] - norm.c_mean[a]) / norm.c_scale) as f32));
                }
            }
            Tensor::f_from_slice(&flat)?.f_view([samples.len() as i64, n as i64, 3])?.f_to_device(device)?
        }
    };
    let target = build_targets(&refs, config, norm, base, device)?;
    let starts: Vec<i64> = rollout_starts(samples, steps).into_iter().map(|i| i as i64).collect();
    Ok(Split {
        base_step: &t_base - &x.t_high,
        c_next: &t_base + &target * residual_gain,
        order: Tensor::f_from_slice(&x.mid_order)?.f_view([samples.len() as i64, config.n_mid() as i64])?.f_to_device(device)?,
        starts: Tensor::f_from_slice(&starts)?.f_to_device(device)?,
        high: x.high,
        mid: x.mid,
        low: x.low,
        t_base,
        target,
        len: samples.len() as i64,
    })
}

/// Trains an SPN on `samples` and returns the package of the best epoch, with its
/// metrics and a canary drawn from the validation split.
pub fn train(samples: &[Sample], config: &SpnConfig, options: &TrainOptions) -> Result<ModelPackage> {
    config.validate()?;
    options.validate()?;
    for (i, s) in samples.iter().enumerate() {
        s.validate(config.n_points)
            .map_err(|e| PredictorError::InvalidDataset(format!("sample {i}: {e}")))?;
    }
    crate::dataset::check_object_kind(samples, &config.object_kind)?;
    let steps = options.rollout_steps;
    if steps > 1 && !config.residual {
        return Err(PredictorError::InvalidConfig("a rollout loss needs residual prediction".into()));
    }
    let started = Instant::now();
    let (train_set, val_set) = if steps == 1 {
        split(samples, options.validation_fraction, options.seed)?
    } else {
        split_in_runs(samples, options.validation_fraction, options.seed, 10 * steps)?
    };
    if train_set.len() < 2 {
        return Err(PredictorError::InvalidDataset("fewer than 2 training samples".into()));
    }
    // The linear model on the training split: the base of a linear-base model, and a
    // baseline for every model. A training set whose u does not excite every axis has
    // none, and then cannot train a linear-base model.
    let linear = LinearJacobian::fit(&train_set);
    let jacobian = match (&linear, config.base) {
        (Ok(jc), _) => Some(jc),
        (Err(error), ResidualBase::Linear) => {
            return Err(PredictorError::InvalidDataset(format!(
                "no J_c for the linear base (the paper's network, `--arch paper`, needs none): {error}"
            )));
        }
        (Err(error), ResidualBase::Shape | ResidualBase::Affine) => {
            tracing::warn!(%error, "no linear J_c baseline");
            None
        }
    };
    // The affine model, for a model on the affine base.
    let stored = match config.base {
        ResidualBase::Shape => StoredBase::None,
        ResidualBase::Linear => jacobian.cloned().map_or(StoredBase::None, StoredBase::Linear),
        ResidualBase::Affine => StoredBase::Affine(AffineModel::fit(&train_set).map_err(|e| {
            PredictorError::InvalidDataset(format!("no affine model for the affine base (`--arch linear` needs only J_c): {e}"))
        })?),
    };
    let base = Base::of(config, &stored)?;
    let norm = fit_normalisation(&train_set, config, base)?;
    let device = options.device;
    tch::manual_seed(options.seed as i64);
    let residual_gain = norm.delta_scale / norm.c_scale;
    let tr = prepare(&train_set, config, &norm, base, device, steps, residual_gain)?;
    let va = prepare(&val_set, config, &norm, base, device, steps, residual_gain)?;
    let (n_train, n_val) = (tr.starts.size()[0], va.starts.size()[0]);
    if n_train < 2 || n_val < 1 {
        return Err(PredictorError::InvalidDataset(format!(
            "a rollout loss of {steps} steps needs runs of {steps} consecutive transitions (each starting from the \
             shape the one before ended at) on both sides of the split; the training split has {n_train}, the \
             validation split {n_val}"
        )));
    }

    let vs_g = nn::VarStore::new(device);
    let net = SpnNet::for_config(&vs_g.root(), config);
    let mut opt_g = nn::Adam::default().build(&vs_g, options.learning_rate)?;
    let zeta_adv = 1.0 - options.zeta_mre;
    let vs_d = nn::VarStore::new(device);
    let disc = Discriminator::new(&vs_d.root());
    let mut opt_d = nn::Adam::default().build(&vs_d, options.learning_rate)?;

    let batch = options.batch_size as i64;
    let batches_per_epoch = ((n_train + batch - 1) / batch) as u64;
    let bar = if options.progress {
        ProgressBar::new(options.max_epochs as u64 * batches_per_epoch)
    } else {
        ProgressBar::hidden()
    };
    if let Ok(style) = ProgressStyle::with_template("{bar:40} {pos}/{len} batches, {elapsed} {msg}") {
        bar.set_style(style);
    }

    let mut train_loss = Vec::new();
    let mut validation_loss = Vec::new();
    let mut epoch_seconds = Vec::new();
    let mut best: Option<(f64, usize, Vec<u8>)> = None;
    let mut learning_rate = options.learning_rate;
    let mut since_lr_change = 0usize;
    let total_batches = (options.max_epochs as u64 * batches_per_epoch).max(1) as f64;
    let mut batches_done = 0u64;
    for epoch in 0..options.max_epochs {
        let epoch_started = Instant::now();
        let perm = tr.starts.index_select(0, &Tensor::randperm(n_train, (Kind::Int64, device)));
        let mut epoch_loss = 0.0;
        let mut epoch_batches = 0usize;
        let mut start = 0;
        while start < n_train {
            let len = batch.min(n_train - start);
            // Batch norm needs two samples; a lone trailing sample waits for the next epoch.
            if len < 2 {
                break;
            }
            let idx = perm.narrow(0, start, len);
            start += len;
            if options.cosine_decay {
                let rate = learning_rate * cosine_factor(batches_done as f64 / total_batches);
                opt_g.set_lr(rate);
                opt_d.set_lr(rate);
            }
            batches_done += 1;
            let (l_mre, m) = rollout_loss(&net, &tr, &idx, steps, residual_gain, true);
            let loss = if zeta_adv > 0.0 {
                let t_base = tr.t_base.index_select(0, &idx);
                let target = tr.target.index_select(0, &idx);
                // Discriminator step on real vs (detached) predicted shapes, eq. (58).
                let real = as_shape(&target, &t_base, config, residual_gain);
                let fake = as_shape(&m, &t_base, config, residual_gain);
                let ones = Tensor::ones([len, 1], (Kind::Float, device));
                let zeros = Tensor::zeros([len, 1], (Kind::Float, device));
                let d_real = disc.logits(&real, true);
                let d_fake = disc.logits(&fake.detach(), true);
                let l_d = d_real.binary_cross_entropy_with_logits::<Tensor>(&ones, None, None, Reduction::Mean)
                    + d_fake.binary_cross_entropy_with_logits::<Tensor>(&zeros, None, None, Reduction::Mean);
                opt_d.backward_step(&l_d);
                // Generator step: the non-saturating form of eq. (58)'s Φ term.
                let l_adv = disc
                    .logits(&fake, true)
                    .binary_cross_entropy_with_logits::<Tensor>(&ones, None, None, Reduction::Mean);
                l_mre * options.zeta_mre + l_adv * zeta_adv
            } else {
                l_mre
            };
            opt_g.zero_grad();
            let value = loss.f_double_value(&[])?;
            if !value.is_finite() {
                return Err(PredictorError::Diverged { epoch, what: format!("training loss {value}") });
            }
            loss.backward();
            opt_g.step();
            epoch_loss += value;
            epoch_batches += 1;
            bar.inc(1);
        }
        if let Device::Cuda(index) = device {
            tch::Cuda::synchronize(index as i64);
        }
        epoch_seconds.push(epoch_started.elapsed().as_secs_f64());
        if options.recalibrate_batch_norm {
            recalibrate(&vs_g, &net, &tr)?;
        }
        let val = tch::no_grad(|| -> Result<f64> {
            let mut sum = 0.0;
            let mut s = 0;
            while s < n_val {
                let len = batch.min(n_val - s);
                let (loss, _) = rollout_loss(&net, &va, &va.starts.narrow(0, s, len), steps, residual_gain, false);
                sum += loss.f_double_value(&[])? * len as f64;
                s += len;
            }
            Ok(sum / n_val as f64)
        })?;
        if !val.is_finite() {
            return Err(PredictorError::Diverged { epoch, what: format!("validation loss {val}") });
        }
        train_loss.push(epoch_loss / epoch_batches.max(1) as f64);
        validation_loss.push(val);
        bar.set_message(format!("epoch {epoch}: train {:.4} val {val:.4}", epoch_loss / epoch_batches.max(1) as f64));
        tracing::debug!(epoch, train = epoch_loss / epoch_batches.max(1) as f64, val, "spn epoch");
        let improved = best.as_ref().is_none_or(|(b, _, _)| val < *b);
        if improved {
            best = Some((val, epoch, encode_weights(&vs_g)?));
            since_lr_change = 0;
        } else {
            since_lr_change += 1;
        }
        let best_epoch = best.as_ref().map_or(0, |b| b.1);
        if epoch - best_epoch >= options.patience {
            break;
        }
        if options.plateau_epochs.is_some_and(|p| since_lr_change >= p.max(1)) {
            learning_rate *= 0.5;
            opt_g.set_lr(learning_rate);
            opt_d.set_lr(learning_rate);
            since_lr_change = 0;
            tracing::debug!(epoch, learning_rate, "learning rate halved on a plateau");
        }
        if options.max_seconds.is_some_and(|limit| started.elapsed().as_secs_f64() >= limit) {
            break;
        }
    }
    bar.finish_and_clear();
    let (_, best_epoch, weights) =
        best.ok_or_else(|| PredictorError::InvalidDataset("no epoch completed".into()))?;

    // Package once with a provisional canary, load it back, then pick as canary the
    // validation sample of median error: representative, not the easiest one.
    let first = val_set.first().ok_or_else(|| PredictorError::InvalidDataset("empty validation split".into()))?;
    let mut package = ModelPackage {
        metadata: PackageMetadata {
            format_version: FORMAT_VERSION,
            config: config.clone(),
            normalisation: norm,
            training: TrainingSummary {
                train_samples: train_set.len(),
                validation_samples: val_set.len(),
                epochs_run: train_loss.len(),
                best_epoch,
                train_loss,
                validation_loss,
                validation_mean_point_error_m: 0.0,
                validation_no_change_error_m: 0.0,
                validation_linear_error_m: None,
                seconds: 0.0,
                epoch_seconds,
                seed: options.seed,
                learning_rate: options.learning_rate,
                batch_size: options.batch_size,
                zeta_mre: options.zeta_mre,
                rollout_steps: steps,
            },
            canary: Canary { sample: first.clone(), expected_prediction: first.c_next.clone(), expected_error_m: 0.0 },
            producer: format!("shapeservo-gpu-predictor {}", env!("CARGO_PKG_VERSION")),
            linear_jacobian: match &stored {
                StoredBase::Linear(jc) => Some(jc.rows()),
                _ => None,
            },
            affine_base: match &stored {
                StoredBase::Affine(a) => Some(a.parts()),
                _ => None,
            },
        },
        weights,
    };
    let predictor = Predictor::from_package(&package, device)?;
    let mut errors = Vec::with_capacity(val_set.len());
    let mut predictions = Vec::with_capacity(val_set.len());
    for chunk in val_set.chunks(options.batch_size) {
        let inputs: Vec<&PredictInput> = chunk.iter().map(|s| &s.input).collect();
        for (s, p) in chunk.iter().zip(predictor.predict_refs(&inputs)?) {
            errors.push(mean_point_error(&p, &s.c_next));
            predictions.push(p);
        }
    }
    let n_val = errors.len().max(1) as f64;
    let mean_error = errors.iter().sum::<f64>() / n_val;
    let no_change = val_set.iter().map(|s| mean_point_error(&s.input.c_k, &s.c_next)).sum::<f64>() / n_val;
    // The linear baseline on the same split (none where J_c could not be fitted).
    let linear = jacobian
        .map(|jc| val_set.iter().map(|s| mean_point_error(&jc.predict(&s.input), &s.c_next)).sum::<f64>() / n_val);
    let mut order: Vec<usize> = (0..errors.len()).collect();
    order.sort_by(|&a, &b| errors[a].total_cmp(&errors[b]));
    let median = order.get(order.len() / 2).copied().unwrap_or(0);
    let t = &mut package.metadata;
    t.training.validation_mean_point_error_m = mean_error;
    t.training.validation_no_change_error_m = no_change;
    t.training.validation_linear_error_m = linear;
    t.training.seconds = started.elapsed().as_secs_f64();
    if let (Some(sample), Some(pred)) = (val_set.get(median), predictions.get(median)) {
        t.canary = Canary { sample: sample.clone(), expected_prediction: pred.clone(), expected_error_m: errors[median] };
    }
    tracing::info!(
        epochs = t.training.epochs_run,
        best_epoch,
        val_error_m = mean_error,
        no_change_m = no_change,
        linear_m = ?linear,
        "spn trained"
    );
    Ok(package)
}

/// Re-estimates the batch-norm running statistics of `net`'s current weights over the
/// training split, in place, so that they are those of these weights rather than a
/// momentum average over the steps that led to them. Each chunk of the split runs once in
/// training mode without gradients, from running statistics set to zero, which then hold
/// the chunk's own statistics times the momentum; the chunks' means and second moments are
/// pooled into the split's.
fn recalibrate(vs: &nn::VarStore, net: &SpnNet, tr: &Split) -> Result<()> {
    /// Chunks this large keep the spread of the chunks' means out of the pooled variance.
    const CHUNK: i64 = 256;
    let variables = vs.variables();
    let layers: Vec<(Tensor, Tensor)> = variables
        .iter()
        .filter_map(|(name, mean)| {
            let prefix = name.strip_suffix("running_mean")?;
            Some((mean.shallow_clone(), variables.get(&format!("{prefix}running_var"))?.shallow_clone()))
        })
        .collect();
    tch::no_grad(|| -> Result<()> {
        let mut pooled: Vec<(Tensor, Tensor)> =
            layers.iter().map(|(mean, var)| (mean.zeros_like(), var.zeros_like())).collect();
        let mut total = 0.0;
        let mut start = 0;
        while start + 1 < tr.len {
            let len = CHUNK.min(tr.len - start);
            for (mean, var) in &layers {
                let _ = mean.shallow_clone().f_zero_()?;
                let _ = var.shallow_clone().f_zero_()?;
            }
            let _ = net.forward_t(
                &tr.high.narrow(0, start, len),
                &tr.mid.narrow(0, start, len),
                &tr.low.narrow(0, start, len),
                true,
            );
            for ((mean, var), (sum, square)) in layers.iter().zip(&mut pooled) {
                let m = mean / BATCH_NORM_MOMENTUM;
                *square += (var / BATCH_NORM_MOMENTUM + m.square()) * len as f64;
                *sum += m * len as f64;
            }
            total += len as f64;
            start += len;
        }
        for ((mean, var), (sum, square)) in layers.iter().zip(&pooled) {
            let m = sum / total;
            mean.shallow_clone().f_copy_(&m)?;
            var.shallow_clone().f_copy_(&(square / total - m.square()))?;
        }
        Ok(())
    })
}

/// A package with freshly initialised (untrained) weights, for latency benchmarks
/// and for exercising the plumbing. Its recorded validation error is the error
/// it makes on `canary`, so it passes its own canary check and nothing more.
pub fn untrained(config: &SpnConfig, canary: Sample, seed: u64, device: Device) -> Result<ModelPackage> {
    config.validate()?;
    if config.base != ResidualBase::Shape {
        return Err(PredictorError::InvalidConfig("an untrained package has no J_c or affine model: use the paper's base".into()));
    }
    canary.validate(config.n_points)?;
    tch::manual_seed(seed as i64);
    let vs = nn::VarStore::new(device);
    let _net = SpnNet::for_config(&vs.root(), config);
    let mut package = ModelPackage {
        metadata: PackageMetadata {
            format_version: FORMAT_VERSION,
            config: config.clone(),
            normalisation: crate::config::Normalisation::identity(),
            training: TrainingSummary {
                train_samples: 0,
                validation_samples: 0,
                epochs_run: 0,
                best_epoch: 0,
                train_loss: Vec::new(),
                validation_loss: Vec::new(),
                validation_mean_point_error_m: 0.0,
                validation_no_change_error_m: mean_point_error(&canary.input.c_k, &canary.c_next),
                validation_linear_error_m: None,
                seconds: 0.0,
                epoch_seconds: Vec::new(),
                seed,
                learning_rate: 0.0,
                batch_size: 0,
                zeta_mre: 1.0,
                rollout_steps: 1,
            },
            canary: Canary { expected_prediction: canary.c_next.clone(), sample: canary, expected_error_m: 0.0 },
            producer: format!("shapeservo-gpu-predictor {}", env!("CARGO_PKG_VERSION")),
            linear_jacobian: None,
            affine_base: None,
        },
        weights: encode_weights(&vs)?,
    };
    let predictor = Predictor::from_package(&package, device)?;
    let prediction = predictor.predict(&package.metadata.canary.sample.input)?;
    let err = mean_point_error(&prediction, &package.metadata.canary.sample.c_next);
    package.metadata.training.validation_mean_point_error_m = err;
    package.metadata.canary.expected_error_m = err;
    package.metadata.canary.expected_prediction = prediction;
    Ok(package)
}
