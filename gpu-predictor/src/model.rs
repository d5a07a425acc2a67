//! The SPN of Fig. 49: three CMLPs (multi-resolution encoder) and the
//! discriminator network, as tch modules.
//!
//! Parameter names (`high.conv0.weight`, `high.bn0.running_mean`, `head.bias`, ...)
//! match `python/spn.py`, so both load the same weight file.

use tch::nn::{self, Module, ModuleT};
use tch::Tensor;

use crate::config::{
    Head, ResidualBase, SpnConfig, CMLP_FEATURE_DIM, CMLP_WIDTHS, DISCRIMINATOR_FC_WIDTHS, DISCRIMINATOR_LATENT_DIM,
    DISCRIMINATOR_WIDTHS, INPUT_CHANNELS,
};

/// The weight of a batch's statistics in the batch-norm running averages (PyTorch's
/// default, which `python/spn.py` keeps).
pub(crate) const BATCH_NORM_MOMENTUM: f64 = 0.1;

/// A point-wise MLP of 1×1 convolutions with batch norm and ReLU after each layer.
#[derive(Debug)]
struct PointMlp {
    convs: Vec<nn::Conv1D>,
    norms: Vec<nn::BatchNorm>,
}

impl PointMlp {
    fn new(p: &nn::Path, in_channels: i64, widths: &[i64]) -> Self {
        let mut convs = Vec::with_capacity(widths.len());
        let mut norms = Vec::with_capacity(widths.len());
        let mut c_in = in_channels;
        for (i, &w) in widths.iter().enumerate() {
            convs.push(nn::conv1d(p / format!("conv{i}"), c_in, w, 1, Default::default()));
            let config = nn::BatchNormConfig { momentum: BATCH_NORM_MOMENTUM, ..Default::default() };
            norms.push(nn::batch_norm1d(p / format!("bn{i}"), w, config));
            c_in = w;
        }
        Self { convs, norms }
    }

    /// Runs all layers on B×C×L and returns the max-pool over L of the layers
    /// from `first_pooled` on, concatenated (B×Σwidths).
    fn pooled(&self, x: &Tensor, train: bool, first_pooled: usize) -> Tensor {
        let mut h = x.shallow_clone();
        let mut pooled = Vec::with_capacity(self.convs.len());
        for (i, (conv, bn)) in self.convs.iter().zip(&self.norms).enumerate() {
            h = bn.forward_t(&conv.forward(&h), train).relu();
            if i >= first_pooled {
                pooled.push(h.amax([2].as_slice(), false));
            }
        }
        Tensor::cat(&pooled, 1)
    }
}

/// The layer from V to M; both variants are named `head` (weight and bias).
#[derive(Debug)]
enum HeadLayer {
    /// 1920 → N channels, kernel 1: M = head(V), B×N×3.
    PerColumn(nn::Conv1D),
    /// 5760 → 3N: M = head(flatten V) viewed B×N×3.
    Mixed(nn::Linear, i64),
}

/// The multi-resolution encoder (§IV-B): one CMLP per resolution, V = [v̄1, v̄2, v̄3]
/// (B×1920×3), then the head gives M (B×N×3): in Fig. 49 a 1-D convolution with N
/// output channels.
#[derive(Debug)]
pub struct SpnNet {
    high: PointMlp,
    mid: PointMlp,
    low: PointMlp,
    head: HeadLayer,
}

impl SpnNet {
    /// Creates the encoder's variables under `p` for the paper's network on N points.
    pub fn new(p: &nn::Path, n_points: i64) -> Self {
        Self::for_config(p, &SpnConfig::new("any", n_points as usize))
    }

    /// Creates the variables of `config`'s network under `p`. A correction of the linear
    /// or the affine model starts with a zero head, so that before training it is that model.
    pub fn for_config(p: &nn::Path, config: &SpnConfig) -> Self {
        let n_points = config.n_points as i64;
        let zero = config.base != ResidualBase::Shape;
        let head = match config.head {
            Head::PerColumn => {
                let mut c = nn::ConvConfig::default();
                if zero {
                    c.ws_init = nn::Init::Const(0.0);
                    c.bs_init = nn::Init::Const(0.0);
                }
                HeadLayer::PerColumn(nn::conv1d(p / "head", CMLP_FEATURE_DIM, n_points, 1, c))
            }
            Head::Mixed => {
                let mut c = nn::LinearConfig::default();
                if zero {
                    c.ws_init = nn::Init::Const(0.0);
                    c.bs_init = Some(nn::Init::Const(0.0));
                }
                HeadLayer::Mixed(nn::linear(p / "head", 3 * CMLP_FEATURE_DIM, 3 * n_points, c), n_points)
            }
        };
        Self {
            high: PointMlp::new(&(p / "high"), INPUT_CHANNELS, &CMLP_WIDTHS),
            mid: PointMlp::new(&(p / "mid"), INPUT_CHANNELS, &CMLP_WIDTHS),
            low: PointMlp::new(&(p / "low"), INPUT_CHANNELS, &CMLP_WIDTHS),
            head,
        }
    }

    /// v̄_i of one resolution: max-pooled outputs of the last four CMLP layers (B×1920).
    pub fn cmlp_features(&self, resolution: usize, x: &Tensor, train: bool) -> Tensor {
        let mlp = match resolution {
            0 => &self.high,
            1 => &self.mid,
            _ => &self.low,
        };
        mlp.pooled(x, train, 1)
    }

    /// The augmented feature matrix V (B×1920×3).
    pub fn feature_matrix(&self, high: &Tensor, mid: &Tensor, low: &Tensor, train: bool) -> Tensor {
        let v = [
            self.cmlp_features(0, high, train),
            self.cmlp_features(1, mid, train),
            self.cmlp_features(2, low, train),
        ];
        Tensor::stack(&v, 2)
    }

    /// M (B×N×3) from the three B×9×L inputs; ĉ_{k+1} = vec(M) after de-normalisation.
    pub fn forward_t(&self, high: &Tensor, mid: &Tensor, low: &Tensor, train: bool) -> Tensor {
        let v = self.feature_matrix(high, mid, low, train);
        match &self.head {
            HeadLayer::PerColumn(conv) => conv.forward(&v),
            HeadLayer::Mixed(linear, n) => linear.forward(&v.flatten(1, 2)).view([-1, *n, 3]),
        }
    }
}

/// The discriminator network Ψ (§IV-C) on shapes B×N×3; returns logits B×1
/// (the sigmoid is folded into the loss for numerical stability).
#[derive(Debug)]
pub struct Discriminator {
    mlp: PointMlp,
    fc: Vec<nn::Linear>,
}

impl Discriminator {
    pub fn new(p: &nn::Path) -> Self {
        let mlp = PointMlp::new(&(p / "mlp"), 3, &DISCRIMINATOR_WIDTHS);
        let mut fc = Vec::with_capacity(DISCRIMINATOR_FC_WIDTHS.len());
        let mut d_in = DISCRIMINATOR_LATENT_DIM;
        for (i, &w) in DISCRIMINATOR_FC_WIDTHS.iter().enumerate() {
            fc.push(nn::linear(p / format!("fc{i}"), d_in, w, Default::default()));
            d_in = w;
        }
        Self { mlp, fc }
    }

    /// The latent vector m (B×1792): max-pool of the last three MLP layers.
    pub fn latent(&self, shapes: &Tensor, train: bool) -> Tensor {
        self.mlp.pooled(&shapes.transpose(1, 2), train, 1)
    }

    /// Logits B×1; Ψ(·) = sigmoid(logits).
    pub fn logits(&self, shapes: &Tensor, train: bool) -> Tensor {
        let mut h = self.latent(shapes, train);
        let last = self.fc.len().saturating_sub(1);
        for (i, layer) in self.fc.iter().enumerate() {
            h = layer.forward(&h);
            if i < last {
                h = h.relu();
            }
        }
        h
    }
}
