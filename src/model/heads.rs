//! Actor and twin critic (DrQ-v2's layout), the truncated-normal action sampling, the σ
//! schedule, the MLP and its builders (PyTorch's and rlkit's initialisations), and the tensor
//! helpers the CQL regularisers and the squashed-Gaussian log-density share.
//!
//! Each head optionally starts with its own trunk, Linear → LayerNorm → tanh (DrQ-v2's
//! 50-d trunk): used when the heads sit on raw conv features (`--freeze conv`, `scratch`), and
//! absent when they sit on BPR's frozen 256-d features (`--freeze all`).

use crate::model::encoder::linear;
use crate::model::linear::forward_rows;
use burn::module::Module;
use burn::nn::{LayerNorm, LayerNormConfig, Linear};
use burn::optim::GradientsParams;
use burn::tensor::activation::{relu, tanh};
use burn::tensor::{Device, Tensor};
use rand::Rng;

/// Shapes of the heads.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct HeadsConfig {
    /// Width of the features the heads receive.
    pub input_dim: usize,
    /// Trunk output width, or `None` for no trunk.
    pub trunk_dim: Option<usize>,
    pub hidden_dim: usize,
    pub action_dim: usize,
}

impl HeadsConfig {
    fn head_input(&self) -> usize {
        self.trunk_dim.unwrap_or(self.input_dim)
    }
}

#[derive(Module, Debug)]
pub struct Trunk {
    pub linear: Linear,
    pub norm: LayerNorm,
}

impl Trunk {
    fn new(d_in: usize, d_out: usize, rng: &mut impl Rng, device: &Device) -> Self {
        Trunk {
            linear: linear(d_in, d_out, rng, device),
            norm: LayerNormConfig::new(d_out).init(device),
        }
    }
    pub fn forward(&self, x: Tensor<2>) -> Tensor<2> {
        tanh(self.norm.forward(forward_rows(&self.linear, x)))
    }
}

/// Linear layers with ReLU between them (none after the last).
#[derive(Module, Debug)]
pub struct Mlp {
    pub layers: Vec<Linear>,
}

impl Mlp {
    /// DrQ-v2's initialisation (orthogonal weights, zero biases).
    pub fn new(dims: &[usize], rng: &mut impl Rng, device: &Device) -> Self {
        Self::from_dims(dims, |d_in, d_out| linear(d_in, d_out, rng, device))
    }
    /// Layers `dims[0] → dims[1] → …`, each made by `layer(d_in, d_out)`.
    pub fn from_dims(dims: &[usize], mut layer: impl FnMut(usize, usize) -> Linear) -> Self {
        Mlp {
            layers: dims.windows(2).map(|w| layer(w[0], w[1])).collect(),
        }
    }
    pub fn forward(&self, x: Tensor<2>) -> Tensor<2> {
        let last = self.layers.len() - 1;
        self.layers.iter().enumerate().fold(x, |x, (i, l)| {
            if i < last {
                relu(forward_rows(l, x))
            } else {
                forward_rows(l, x)
            }
        })
    }

    /// Output of the last hidden layer (after its ReLU).
    pub fn penultimate(&self, x: Tensor<2>) -> Tensor<2> {
        let last = self.layers.len() - 1;
        self.layers[..last]
            .iter()
            .fold(x, |x, l| relu(forward_rows(l, x)))
    }
}

pub fn apply_trunk(trunk: &Option<Trunk>, x: Tensor<2>) -> Tensor<2> {
    match trunk {
        Some(t) => t.forward(x),
        None => x,
    }
}

#[derive(Module, Debug)]
pub struct Actor {
    pub trunk: Option<Trunk>,
    pub policy: Mlp,
}

impl Actor {
    pub fn new(cfg: &HeadsConfig, rng: &mut impl Rng, device: &Device) -> Self {
        Actor {
            trunk: cfg
                .trunk_dim
                .map(|t| Trunk::new(cfg.input_dim, t, rng, device)),
            policy: Mlp::new(
                &[
                    cfg.head_input(),
                    cfg.hidden_dim,
                    cfg.hidden_dim,
                    cfg.action_dim,
                ],
                rng,
                device,
            ),
        }
    }
    /// The deterministic action tanh(μ) (what evaluation uses).
    pub fn mean(&self, features: Tensor<2>) -> Tensor<2> {
        tanh(self.policy.forward(apply_trunk(&self.trunk, features)))
    }
}

#[derive(Module, Debug)]
pub struct Critic {
    pub trunk: Option<Trunk>,
    pub q1: Mlp,
    pub q2: Mlp,
}

impl Critic {
    pub fn new(cfg: &HeadsConfig, rng: &mut impl Rng, device: &Device) -> Self {
        let dims = [
            cfg.head_input() + cfg.action_dim,
            cfg.hidden_dim,
            cfg.hidden_dim,
            1,
        ];
        Critic {
            trunk: cfg
                .trunk_dim
                .map(|t| Trunk::new(cfg.input_dim, t, rng, device)),
            q1: Mlp::new(&dims, rng, device),
            q2: Mlp::new(&dims, rng, device),
        }
    }
    /// The Q heads' input: embedded features and actions side by side.
    pub fn input(&self, features: Tensor<2>, action: Tensor<2>) -> Tensor<2> {
        Tensor::cat(vec![self.embed(features), action], 1)
    }
    /// The features the Q heads see: the trunk's output, or the features themselves.
    pub fn embed(&self, features: Tensor<2>) -> Tensor<2> {
        apply_trunk(&self.trunk, features)
    }
    /// (Q1, Q2) of embedded features (`embed`) and actions.
    pub fn heads(&self, embedded: Tensor<2>, action: Tensor<2>) -> (Tensor<2>, Tensor<2>) {
        let x = Tensor::cat(vec![embedded, action], 1);
        // Side by side: the heads share nothing but their input.
        rayon::join(|| self.q1.forward(x.clone()), || self.q2.forward(x.clone()))
    }
    /// (Q1, Q2), each (B, 1).
    pub fn forward(&self, features: Tensor<2>, action: Tensor<2>) -> (Tensor<2>, Tensor<2>) {
        self.heads(self.embed(features), action)
    }
    /// Q1's penultimate layer, for the effective dimension of the critic's representation.
    pub fn penultimate(&self, features: Tensor<2>, action: Tensor<2>) -> Tensor<2> {
        self.q1.penultimate(self.input(features, action))
    }
}

/// The gradients of `l1 + l2`, where `l1` is a loss of Q1's output only and `l2` of Q2's, as
/// two backward passes on two threads. For a critic with no trunk on an untracked input, the
/// heads share no parameter and no tracked input, so each loss has a graph of its own and the
/// result equals one backward of the sum bit for bit (the gradient of a sum reaching each term
/// is 1). `l1 + l2` must not have been built on the tracked losses (that joins the graphs).
pub fn twin_head_grads(critic: &Critic, l1: Tensor<1>, l2: Tensor<1>) -> GradientsParams {
    assert!(
        critic.trunk.is_none(),
        "heads behind a shared trunk share one graph"
    );
    let head = |l: Tensor<1>, q: &Mlp| {
        let mut grads = l.backward();
        GradientsParams::from_module(&mut grads, q)
    };
    let (mut g1, mut g2) = rayon::join(|| head(l1, &critic.q1), || head(l2, &critic.q2));
    struct Move<'a>(&'a mut GradientsParams, &'a mut GradientsParams);
    impl burn::module::ModuleVisitor for Move<'_> {
        fn visit_float<const D: usize>(&mut self, p: &burn::module::Param<Tensor<D>>) {
            if let Some(g) = self.0.remove::<D>(p.id) {
                self.1.register::<D>(p.id, g);
            }
        }
    }
    critic.q2.visit(&mut Move(&mut g2, &mut g1));
    g1
}

/// DrQ-v2's truncated-normal sample: μ + clip(σ·ε, ±clip), clamped to ±(1 − 1e-6) with a
/// straight-through gradient (the clamp passes gradients as if it were the identity).
/// `noise` is ε ~ N(0, 1), drawn by the caller so that runs are reproducible on any backend.
pub fn sample_action(mean: Tensor<2>, sigma: f64, clip: f64, noise: Tensor<2>) -> Tensor<2> {
    let eps = noise.mul_scalar(sigma).clamp(-clip, clip);
    let x = mean + eps;
    let bound = 1.0 - 1e-6;
    let clamped = x.clone().clamp(-bound, bound);
    x.clone() - x.detach() + clamped.detach()
}

/// V-D4RL's exploration schedule `linear(from, to, duration)`, in updates.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct SigmaSchedule {
    pub from: f64,
    pub to: f64,
    pub updates: u64,
}

impl SigmaSchedule {
    pub fn at(&self, update: u64) -> f64 {
        let mix = (update as f64 / self.updates.max(1) as f64).clamp(0.0, 1.0);
        (1.0 - mix) * self.from + mix * self.to
    }
}

pub use crate::model::params::{detached_copy, polyak};

/// Standard normal noise of a given shape from the run's generator.
pub fn normal_noise(rng: &mut impl Rng, rows: usize, cols: usize, device: &Device) -> Tensor<2> {
    use rand_distr::{Distribution, StandardNormal};
    let v: Vec<f32> = (0..rows * cols)
        .map(|_| StandardNormal.sample(rng))
        .collect();
    crate::data::tensors::matrix(&v, rows, cols, device)
}

/// An MLP `dims[0] → … → dims[last]` of layers with PyTorch's default initialisation (TD3+BC's,
/// CQL's as vbpr runs it, the behaviour SAC's).
pub fn torch_mlp(dims: &[usize], rng: &mut impl Rng, device: &Device) -> Mlp {
    Mlp::from_dims(dims, |i, o| {
        super::init::fan_in_uniform_linear(i, o, rng, device)
    })
}

/// An MLP of `nn.Linear`s `dims[0] → … → dims[last]` as rlkit's `Mlp` initialises it: hidden
/// layers by `fanin_init` (fan = the layer's output width) with biases 0.1, the last layer
/// U(±`output_bound`) (rlkit's `init_w`: 3e-3 for an `Mlp`, 1e-3 for a policy's heads).
pub fn rlkit_mlp(dims: &[usize], output_bound: f64, rng: &mut impl Rng, device: &Device) -> Mlp {
    let last = dims.len() - 2;
    let layers = dims
        .windows(2)
        .enumerate()
        .map(|(l, w)| {
            let out = (l == last).then_some(output_bound);
            let (weight, bias) = super::init::rlkit_layer(w[0], w[1], w[1], out, rng);
            burn::nn::Linear {
                weight: burn::module::Param::from_data(
                    burn::tensor::TensorData::new(weight, [w[0], w[1]]),
                    device,
                ),
                bias: Some(burn::module::Param::from_data(
                    burn::tensor::TensorData::new(bias, [w[1]]),
                    device,
                )),
            }
        })
        .collect();
    Mlp { layers }
}

/// Row-wise log Σ exp, stabilised by the row maximum: (B, K) → (B, 1) (CQL's regulariser, on
/// pixels and on state).
pub fn logsumexp(x: Tensor<2>) -> Tensor<2> {
    let m = x.clone().max_dim(1).detach();
    (x - m.clone()).exp().sum_dim(1).log() + m
}

/// Each row repeated `k` times: (B, F) → (B·k, F), rows b·k .. b·k + k − 1 copies of row b.
pub fn repeat_rows(x: Tensor<2>, k: usize) -> Tensor<2> {
    let [b, f] = x.dims();
    x.unsqueeze_dim::<3>(1).repeat_dim(1, k).reshape([b * k, f])
}

/// log |d tanh(u)/du| = log(1 − tanh²u), the correction log π subtracts from the Gaussian's
/// log-density, in one of two forms.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum LogDet {
    /// log(1 − tanh²u + 1e-6), as rlkit's and lifelong_rl's `TanhNormal.log_prob` compute it
    /// (the BPR authors' CQL and EDAC): the 1e-6 bounds the term below by log 1e-6 ≈ −13.8, so
    /// it departs from the exact value once |u| ≳ 6.
    Rlkit,
    /// 2·(log 2 − u − softplus(−2u)), exact for every u (what the behaviour SAC uses).
    Exact,
}

/// log π of a tanh-squashed Gaussian sample u = μ + σ·ε, summed over actions: the Gaussian term
/// minus log(1 − tanh²(u)) in the form `log_det` names.
pub fn squashed_log_prob(
    u: Tensor<2>,
    eps: Tensor<2>,
    log_std: Tensor<2>,
    log_det: LogDet,
) -> Tensor<2> {
    (standard_log_density(eps, log_std) - tanh_log_det(u, log_det)).sum_dim(1)
}

/// The Gaussian log-density of u = μ + σ·ε at u, element by element: −ε²/2 − log σ − ½ log 2π.
pub fn standard_log_density(eps: Tensor<2>, log_std: Tensor<2>) -> Tensor<2> {
    let half_log_2pi = 0.5 * (2.0 * std::f64::consts::PI).ln();
    eps.square().mul_scalar(-0.5) - log_std - half_log_2pi
}

/// log(1 − tanh²u), element by element, in the form `log_det` names: rlkit's
/// log(1 − tanh²u + 1e-6), or the exact 2·(log 2 − u − softplus(−2u)).
pub fn tanh_log_det(u: Tensor<2>, log_det: LogDet) -> Tensor<2> {
    match log_det {
        LogDet::Rlkit => rlkit_log_det(burn::tensor::activation::tanh(u)),
        LogDet::Exact => (u.clone().neg()
            - burn::tensor::activation::softplus(u.mul_scalar(-2.0), 1.0))
        .add_scalar(std::f64::consts::LN_2)
        .mul_scalar(2.0),
    }
}

/// rlkit's `TanhNormal` correction of an action a = tanh(u): log(1 − a² + 1e-6).
pub fn rlkit_log_det(action: Tensor<2>) -> Tensor<2> {
    action.square().neg().add_scalar(1.0 + 1e-6).log()
}

/// Uniform noise in [lo, hi) of a given shape.
pub fn uniform_noise(
    rng: &mut impl Rng,
    rows: usize,
    cols: usize,
    lo: f32,
    hi: f32,
    device: &Device,
) -> Tensor<2> {
    let v: Vec<f32> = (0..rows * cols).map(|_| rng.random_range(lo..hi)).collect();
    crate::data::tensors::matrix(&v, rows, cols, device)
}

/// Mean squared error over all elements.
pub fn mse(a: Tensor<2>, b: Tensor<2>) -> Tensor<1> {
    (a - b).square().mean()
}
