//! EDAC on state (An et al. 2021), the BPR paper's third D4RL backbone, as the authors'
//! lifelong_rl code runs it (`EDAC_BPR/lifelong_rl/trainers/q_learning/sac.py`, `scripts/sac.py`):
//! SAC with a tanh-Gaussian policy (3×256 ReLU) and N Q-functions (3×256 ReLU each) held as one
//! ensemble — every layer one batched product of (N, B, ·) by (N, ·, ·) weights — with
//!
//!   critic  Σ_i mean_b (Q_i(s, a) − y)² + η · mean_b Σ_{i≠j} ⟨ĝ_i, ĝ_j⟩ / (N − 1),
//!           ĝ_i = ∇_a Q_i(s, a) / (‖∇_a Q_i(s, a)‖ + 1e-10) at the data's actions,
//!   target  y = r + γ·(1 − done)·(min_i Q̄_i(s', a') − α·log π(a'|s')),  a' ~ π(·|s'),
//!   policy  mean(α·log π(ã|s) − min_i Q_i(s, ã)),  ã ~ π(·|s) reparameterised,
//!   α       −mean(log α · (log π(ã|s) − |A|)),  log α from 0,
//!
//! every loss from the parameters before this update (the trainer computes them all, then steps
//! α, the policy and the Qs), targets Polyak-averaged (τ 0.005) every update, Adam 3e-4 for all.
//! η ≤ 0 is SAC-N (no diversity term).
//!
//! The diversity term needs ∇_a Q inside a loss that is itself differentiated — PyTorch's
//! double backward, which burn 0.22 does not have. For a ReLU network the gradient has a closed
//! form that is differentiable in the weights: with m_l the ReLU masks of the forward pass
//! (constants: ReLU's second derivative is zero wherever it is defined),
//! ∇_a Q = W_0,aᵀ (m_0 ⊙ W_1ᵀ (m_1 ⊙ … (m_{L−1} ⊙ W_Lᵀ))), so autodiff of that expression gives
//! exactly what PyTorch's `create_graph=True` gives. The pairwise sum uses
//! Σ_{i≠j} ⟨ĝ_i, ĝ_j⟩ = ‖Σ_i ĝ_i‖² − Σ_i ‖ĝ_i‖² (the code's masked einsum, in O(N) not O(N²)).
//!
//! Initialisation as lifelong_rl's: hidden layers U(±1/√fan) with biases 0.1 (`fanin_init`,
//! whose fan is `weight.size(0)`: the input width for the ensemble's (in, out) weights, the
//! output width for the policy's `nn.Linear` (out, in) ones), output layers U(±3e-3) for the Qs
//! and U(±1e-3) for the policy, log σ clamped to [−5, 2]. The policy's μ and log σ heads are one
//! layer of 2|A| outputs (the same function as lifelong_rl's two). log π with `TanhNormal`'s
//! log(1 − tanh²u + 1e-6) (`log_det: rlkit`; `exact` for the stable softplus form), the target
//! ensemble drawn on its own as `sac_config.py`'s `group_init(2, …)` builds it (`targets:
//! separate`; `copy` starts it as the online one); no behaviour-cloning warm-up
//! (`policy_eval_start` is 0 in `sac.py`).

use super::{alpha_loss, scalar, GaussianPolicy, LogScalar, StateBatch};
use super::{LogDet, TanhGaussianForm, TargetStart};
pub use crate::model::ensemble_critic::{EnsembleCritic, EnsembleForward, EnsembleLinear};
use crate::model::heads::normal_noise;
use crate::model::heads::rlkit_mlp;
use crate::model::params::detached_copy;
use crate::model::params::CheckpointParts;
use crate::model::params::Target;
use crate::optim::{adam, Trained};

use burn::optim::GradientsParams;
use burn::tensor::{Device, Tensor};
use rand::Rng;
use serde::{Deserialize, Serialize};

/// EDAC's settings (lifelong_rl `scripts/sac.py` defaults; N and η per dataset from EDAC's
/// hyperparameter table — see `configs/agent-state.json`).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EdacSettings {
    pub hidden_dim: usize,
    pub hidden_layers: usize,
    /// N: Q-functions in the ensemble.
    pub num_critics: usize,
    /// η: weight of the ensemble-gradient diversity term (≤ 0: SAC-N).
    pub eta: f64,
    pub policy_lr: f64,
    pub qf_lr: f64,
    pub gamma: f64,
    pub tau: f64,
    pub log_std_min: f64,
    pub log_std_max: f64,
    /// log π's tanh correction: lifelong_rl's log(1 − tanh²u + 1e-6) or the exact form.
    pub log_det: LogDet,
    /// The target ensemble: drawn on its own (the authors') or copied from the online one.
    pub targets: TargetStart,
}

impl Default for EdacSettings {
    fn default() -> Self {
        EdacSettings {
            hidden_dim: 256,
            hidden_layers: 3,
            num_critics: 10,
            eta: 5.0,
            policy_lr: 3e-4,
            qf_lr: 3e-4,
            gamma: 0.99,
            tau: 5e-3,
            log_std_min: -5.0,
            log_std_max: 2.0,
            log_det: LogDet::Rlkit,
            targets: TargetStart::Separate,
        }
    }
}

impl From<&EdacSettings> for TanhGaussianForm {
    fn from(s: &EdacSettings) -> Self {
        TanhGaussianForm {
            min: s.log_std_min,
            max: s.log_std_max,
            log_det: s.log_det,
        }
    }
}

/// EDAC's diversity term: mean over the batch of Σ_{i≠j} ⟨ĝ_i, ĝ_j⟩ / (N − 1), ĝ the
/// normalised action gradients (N, B, A).
pub fn diversity_loss(grads: Tensor<3>) -> Tensor<1> {
    let [n, b, _] = grads.dims();
    // The clamp keeps a zero gradient's norm differentiable (PyTorch's norm backward gives 0
    // there); it changes no norm above 1e-15.
    let norm = grads
        .clone()
        .square()
        .sum_dim(2)
        .clamp_min(1e-30)
        .sqrt()
        .add_scalar(1e-10);
    let unit = grads / norm;
    let together = unit.clone().sum_dim(0).square().sum();
    let own = unit.square().sum();
    (together - own).div_scalar((b * (n - 1).max(1)) as f64)
}

/// The draws of one update: the policy's noise at s and at s'.
pub struct EdacNoise {
    pub pi: Tensor<2>,
    pub next: Tensor<2>,
}

impl EdacNoise {
    pub fn draw(rng: &mut impl Rng, b: usize, a: usize, device: &Device) -> Self {
        EdacNoise {
            pi: normal_noise(rng, b, a, device),
            next: normal_noise(rng, b, a, device),
        }
    }
}

/// Every loss of one update, from the same parameters.
pub struct EdacLosses {
    pub policy: Tensor<1>,
    pub alpha: Tensor<1>,
    /// Σ_i of the members' TD losses.
    pub td: Tensor<1>,
    /// The diversity term before η (None for SAC-N).
    pub diversity: Option<Tensor<1>>,
    /// td + η·diversity: what the Qs descend.
    pub critic: Tensor<1>,
    /// The temperature α these losses used (detached).
    pub temperature: Tensor<2>,
}

pub fn edac_losses(
    policy: &GaussianPolicy,
    critic: &EnsembleCritic,
    target: &EnsembleCritic,
    log_alpha: &LogScalar,
    b: &StateBatch,
    noise: &EdacNoise,
    s: &EdacSettings,
) -> EdacLosses {
    let [batch, a] = b.action.dims();
    let alpha = log_alpha.value().detach();
    let (new_actions, log_pi) = policy.sample(b.state.clone(), noise.pi.clone(), s);
    let alpha_l = alpha_loss(log_alpha, log_pi.clone(), -(a as f64));
    // The policy climbs min Q of an untracked copy: its loss trains no Q.
    let held = detached_copy(critic);
    let policy_l = (log_pi * alpha.clone() - held.min(b.state.clone(), new_actions)).mean();
    // The soft TD target, a' drawn without a graph.
    let (next_actions, next_log_pi) =
        detached_copy(policy).sample(b.next_state.clone(), noise.next.clone(), s);
    let soft = target.min(b.next_state.clone(), next_actions) - next_log_pi * alpha.clone();
    let y = (b.reward.clone() + b.not_done.clone() * soft.mul_scalar(s.gamma)).detach();
    let fwd = critic.forward_masks(b.state.clone(), b.action.clone());
    let td = (fwd.q - y.unsqueeze::<3>())
        .square()
        .sum()
        .div_scalar(batch as f64);
    let diversity = (s.eta > 0.0).then(|| diversity_loss(critic.action_gradient(&fwd.masks, a)));
    let critic_l = match &diversity {
        Some(d) => td.clone() + d.clone().mul_scalar(s.eta),
        None => td.clone(),
    };
    EdacLosses {
        policy: policy_l,
        alpha: alpha_l,
        td,
        diversity,
        critic: critic_l,
        temperature: alpha,
    }
}

/// lifelong_rl's `TanhGaussianPolicy`: rlkit's `Mlp` initialisation, μ and log σ heads U(±1e-3).
fn lifelong_policy(dims: &[usize], rng: &mut impl Rng, device: &Device) -> GaussianPolicy {
    GaussianPolicy {
        net: rlkit_mlp(dims, 1e-3, rng, device),
    }
}

/// Networks, targets, temperature, optimizers and settings: one EDAC agent.
pub struct Edac {
    pub policy: Trained<GaussianPolicy>,
    pub critic: Trained<EnsembleCritic>,
    target: Target<EnsembleCritic>,
    log_alpha: Trained<LogScalar>,
    pub settings: EdacSettings,
    pub updates: u64,
}

/// Per-update values for the metrics.
pub struct EdacStats {
    /// Σ_i TD / N: one member's TD loss on average (lifelong_rl's "QFs Loss").
    pub critic_loss: Tensor<1>,
    pub policy_loss: Tensor<1>,
    pub diversity: Option<Tensor<1>>,
    pub alpha: Tensor<2>,
}

impl Edac {
    pub fn new(
        state_dim: usize,
        action_dim: usize,
        settings: EdacSettings,
        rng: &mut impl Rng,
        device: &Device,
    ) -> Self {
        let dims = |first: usize, last: usize| {
            let mut d = vec![first];
            d.extend(vec![settings.hidden_dim; settings.hidden_layers]);
            d.push(last);
            d
        };
        let policy = lifelong_policy(&dims(state_dim, 2 * action_dim), rng, device);
        let q_dims = dims(state_dim + action_dim, 1);
        let mut ensemble = || EnsembleCritic::new(settings.num_critics, &q_dims, rng, device);
        let critic = ensemble();
        let target = match settings.targets {
            TargetStart::Separate => Target::copy_of(&ensemble()),
            TargetStart::Copy => Target::copy_of(&critic),
        };
        Edac {
            target,
            policy: Trained::new(policy, adam(1e-8), settings.policy_lr),
            critic: Trained::new(critic, adam(1e-8), settings.qf_lr),
            // lifelong_rl's SACTrainer: α at the policy's rate.
            log_alpha: Trained::new(LogScalar::new(1.0, device), adam(1e-8), settings.policy_lr),
            settings,
            updates: 0,
        }
    }

    /// The target Qs.
    pub fn critic_target(&self) -> &EnsembleCritic {
        &self.target
    }

    /// The checkpoint's contents, once for saving and loading.
    pub fn parts(&mut self, p: &mut impl CheckpointParts) -> anyhow::Result<()> {
        p.trained("policy", &mut self.policy)?;
        p.trained("critic", &mut self.critic)?;
        p.target("critic_target", &[], &mut self.target)?;
        p.trained("log_alpha", &mut self.log_alpha)
    }

    /// One update on `b` with the draws `noise`: every loss from the current parameters, one
    /// backward (each parameter's gradient is its own loss's), then α, the policy and the Qs
    /// step and the targets move by τ.
    pub fn update(&mut self, b: &StateBatch, noise: EdacNoise) -> EdacStats {
        let s = self.settings;
        let l = edac_losses(
            &self.policy,
            &self.critic,
            &self.target,
            &self.log_alpha,
            b,
            &noise,
            &s,
        );
        let total = l.policy.clone() + l.critic.clone() + l.alpha.clone();
        let mut grads = total.backward();
        let g_policy = GradientsParams::from_module(&mut grads, &*self.policy);
        let g_critic = GradientsParams::from_module(&mut grads, &*self.critic);
        let g_alpha = GradientsParams::from_module(&mut grads, &*self.log_alpha);
        self.log_alpha.step(g_alpha);
        self.policy.step(g_policy);
        self.critic.step(g_critic);
        self.target.polyak_from(&self.critic, s.tau);
        self.updates += 1;
        EdacStats {
            critic_loss: l.td.detach().div_scalar(s.num_critics as f64),
            policy_loss: l.policy.detach(),
            diversity: l.diversity.map(|d| d.detach()),
            alpha: l.temperature,
        }
    }
}

impl super::StateLearner for Edac {
    fn step(
        &mut self,
        batch: &StateBatch,
        rng: &mut rand_chacha::ChaCha8Rng,
        device: &Device,
    ) -> super::StepValues {
        let [b, a] = batch.action.dims();
        let stats = self.update(batch, EdacNoise::draw(rng, b, a, device));
        super::StepValues {
            critic_loss: scalar(stats.critic_loss),
            actor_loss: Some(scalar(stats.policy_loss)),
            diversity: stats.diversity.map(scalar),
            ..Default::default()
        }
    }
    fn policy_layers(&self) -> Vec<crate::behaviour::mlp::DenseLayer> {
        super::dense_layers(&self.policy.net)
    }
    super::checkpoint_by_parts!();
}
