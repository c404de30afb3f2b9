//! The BPR encoder and predictor.
//!
//! Encoder (DrQ-v2's conv stack plus BPR's 256-d head): obs/255 − 0.5 → Conv 3×3 (9→32,
//! stride 2) → three Conv 3×3 (32→32) with ReLU → flatten (32·35·35 at 84 px) → Linear →
//! LayerNorm → tanh. Predictor: Linear-ReLU-Linear-ReLU-Linear-tanh to the action dimension.

use super::init::{orthogonal_conv, orthogonal_linear, zeros};
use burn::module::Module;
use burn::nn::conv::{Conv2d, Conv2dConfig};
use burn::nn::{Initializer, LayerNorm, LayerNormConfig, Linear, LinearConfig};
use burn::tensor::activation::{relu, tanh};
use burn::tensor::{Device, Tensor};
use rand::Rng;
use serde::{Deserialize, Serialize};

/// Shapes of the encoder.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct EncoderConfig {
    /// Side of the square input image (84 for V-D4RL's 84px data).
    pub image_size: usize,
    /// Stacked channels: 3 × frame stack.
    pub in_channels: usize,
    pub conv_channels: usize,
    pub feature_dim: usize,
}

impl EncoderConfig {
    /// Side of the last conv map: stride-2 conv, then three valid 3×3 convs.
    pub fn conv_out_size(&self) -> usize {
        (self.image_size - 3) / 2 + 1 - 6
    }
    /// Length of the flattened conv features (39200 at 84 px).
    pub fn repr_dim(&self) -> usize {
        self.conv_channels * self.conv_out_size().pow(2)
    }
}

#[derive(Module, Debug)]
pub struct Encoder {
    pub convs: Vec<Conv2d>,
    pub trunk: Linear,
    pub norm: LayerNorm,
}

fn conv(c_in: usize, c_out: usize, stride: usize, rng: &mut impl Rng, device: &Device) -> Conv2d {
    let mut conv = Conv2dConfig::new([c_in, c_out], [3, 3])
        .with_stride([stride, stride])
        .with_initializer(Initializer::Zeros)
        .init(device);
    conv.weight = orthogonal_conv(rng, c_out, c_in, 3, std::f64::consts::SQRT_2, device);
    conv.bias = Some(zeros(c_out, device));
    conv
}

/// A Linear layer with DrQ-v2's orthogonal weight and zero bias.
pub fn linear(d_in: usize, d_out: usize, rng: &mut impl Rng, device: &Device) -> Linear {
    let mut layer = LinearConfig::new(d_in, d_out)
        .with_initializer(Initializer::Zeros)
        .init(device);
    layer.weight = orthogonal_linear(rng, d_in, d_out, device);
    layer
}

impl Encoder {
    pub fn new(cfg: &EncoderConfig, rng: &mut impl Rng, device: &Device) -> Self {
        let c = cfg.conv_channels;
        let convs = vec![
            conv(cfg.in_channels, c, 2, rng, device),
            conv(c, c, 1, rng, device),
            conv(c, c, 1, rng, device),
            conv(c, c, 1, rng, device),
        ];
        Encoder {
            convs,
            trunk: linear(cfg.repr_dim(), cfg.feature_dim, rng, device),
            norm: LayerNormConfig::new(cfg.feature_dim).init(device),
        }
    }

    /// Flattened conv features of raw pixel values (0..255), shape (B, repr_dim).
    pub fn conv_features(&self, pixels: Tensor<4>) -> Tensor<2> {
        super::conv_stack::conv_features(&self.convs, pixels)
    }

    /// Conv features of raw pixel bytes (B, C, S, S), untracked (no gradient, no graph).
    pub fn conv_features_of_bytes(
        &self,
        bytes: &[u8],
        shape: [usize; 4],
        device: &Device,
    ) -> Tensor<2> {
        super::conv_stack::conv_features_of_bytes(&self.convs, bytes, shape, device)
    }

    /// The 256-d state features of raw pixel bytes, untracked.
    pub fn features_of_bytes(&self, bytes: &[u8], shape: [usize; 4], device: &Device) -> Tensor<2> {
        let h = super::linear::forward_rows(
            &self.trunk,
            self.conv_features_of_bytes(bytes, shape, device),
        );
        tanh(self.norm.forward(h)).detach()
    }

    /// The 256-d state features of raw pixel values.
    pub fn forward(&self, pixels: Tensor<4>) -> Tensor<2> {
        tanh(self.normalized(pixels))
    }

    /// The LayerNorm output before the tanh (what CURL's own encoders output:
    /// `output_logits=True`).
    pub fn normalized(&self, pixels: Tensor<4>) -> Tensor<2> {
        let h = super::linear::forward_rows(&self.trunk, self.conv_features(pixels));
        self.norm.forward(h)
    }
}

#[derive(Module, Debug)]
pub struct Predictor {
    pub layers: Vec<Linear>,
}

impl Predictor {
    pub fn new(
        feature_dim: usize,
        hidden: usize,
        action_dim: usize,
        rng: &mut impl Rng,
        device: &Device,
    ) -> Self {
        Self::with_layers(feature_dim, hidden, action_dim, |i, o| {
            linear(i, o, rng, device)
        })
    }

    /// The same layers with PyTorch's default `nn.Linear` init (uniform ±1/√fan_in): the BPR
    /// release code's predictor, which `drqbcbpr.py` never passes through its `weight_init`.
    pub fn fan_in_uniform(
        feature_dim: usize,
        hidden: usize,
        action_dim: usize,
        rng: &mut impl Rng,
        device: &Device,
    ) -> Self {
        use super::init::fan_in_uniform_linear as layer;
        Self::with_layers(feature_dim, hidden, action_dim, |i, o| {
            layer(i, o, rng, device)
        })
    }

    /// feature_dim → hidden → hidden → action_dim, each layer made by `layer(d_in, d_out)` in
    /// that order (the order the generator is drawn in).
    fn with_layers(
        feature_dim: usize,
        hidden: usize,
        action_dim: usize,
        mut layer: impl FnMut(usize, usize) -> Linear,
    ) -> Self {
        Predictor {
            layers: vec![
                layer(feature_dim, hidden),
                layer(hidden, hidden),
                layer(hidden, action_dim),
            ],
        }
    }

    pub fn forward(&self, features: Tensor<2>) -> Tensor<2> {
        let last = self.layers.len() - 1;
        let mut x = features;
        for (i, layer) in self.layers.iter().enumerate() {
            x = super::linear::forward_rows(layer, x);
            x = if i < last { relu(x) } else { tanh(x) };
        }
        x
    }
}

/// Where BPR's predictor and the agents' heads sit on the encoder.
#[derive(
    Clone, Copy, Debug, Default, PartialEq, Eq, Hash, Serialize, Deserialize, clap::ValueEnum,
)]
#[serde(rename_all = "snake_case")]
pub enum Layout {
    /// The paper's (and the design card's): conv → Linear → LayerNorm → tanh (256-d); the
    /// predictor and, downstream, the heads read the frozen 256-d features.
    #[default]
    Paper,
    /// The BPR release code's (`drqbcbpr.py`): the predictor reads the raw conv features
    /// (39200-d at 84 px); downstream only the convs are frozen and each head trains its own
    /// Linear(39200→50)+LN+tanh trunk (`vbpr train --freeze conv`).
    Release,
}

impl Layout {
    pub fn name(self) -> &'static str {
        match self {
            Layout::Paper => "paper",
            Layout::Release => "release",
        }
    }
}

/// Encoder and predictor, trained together by one optimizer during BPR pretraining.
#[derive(Module, Debug)]
pub struct BprModel {
    pub encoder: Encoder,
    pub predictor: Predictor,
    #[module(skip)]
    pub layout: Layout,
}

impl BprModel {
    pub fn new(
        cfg: &EncoderConfig,
        layout: Layout,
        hidden: usize,
        action_dim: usize,
        rng: &mut impl Rng,
        device: &Device,
    ) -> Self {
        let encoder = Encoder::new(cfg, rng, device);
        let predictor = match layout {
            Layout::Paper => Predictor::new(cfg.feature_dim, hidden, action_dim, rng, device),
            Layout::Release => {
                Predictor::fan_in_uniform(cfg.repr_dim(), hidden, action_dim, rng, device)
            }
        };
        BprModel {
            encoder,
            predictor,
            layout,
        }
    }

    /// Predicted action (before normalisation) for raw pixel observations.
    pub fn forward(&self, pixels: Tensor<4>) -> Tensor<2> {
        let features = match self.layout {
            Layout::Paper => self.encoder.forward(pixels),
            Layout::Release => self.encoder.conv_features(pixels),
        };
        self.predictor.forward(features)
    }
}
