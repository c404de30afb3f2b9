//! TD3+BC on state (Fujimoto & Gu 2021), the BPR paper's D4RL backbone, in one file: actor
//! and twin critic as in the TD3+BC code the BPR authors build on (2×256 ReLU MLPs, PyTorch's
//! default `nn.Linear` init, actor max_action·tanh with max_action 1), target networks for
//! both, hyperparameters bound at construction ([`Td3bcSettings`], the paper's defaults).
//!
//! Critic: a' = clip(π̄(s') + clip(0.2·ε, ±0.5), ±1); y = r + γ·(1 − done)·min(Q̄1, Q̄2)(s', a');
//! loss = MSE(Q1(s, a), y) + MSE(Q2(s, a), y). Every `policy_freq`-th update, the actor:
//! π = π(s), Q = Q1(s, π), λ = α / mean|Q| (detached); loss = −λ·mean(Q) + MSE(π, a); then both
//! targets ← τ·online + (1 − τ)·target. The states are the (normalised) dataset states, or the
//! features of a frozen state encoder.

use super::scalar;
pub use super::StateBatch;
use crate::model::heads::normal_noise;
use crate::model::heads::torch_mlp as mlp;
use crate::model::heads::{detached_copy, mse, polyak, twin_head_grads, Actor, Critic};
use crate::model::params::CheckpointParts;
use crate::model::params::Target;
use crate::optim::{adam, Trained};
use burn::optim::GradientsParams;
use burn::tensor::{Device, Tensor};
use rand::Rng;

/// TD3+BC's defaults (Fujimoto & Gu 2021, Table 4 / the TD3_BC code's `main.py`).
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Td3bcSettings {
    /// Width of both hidden layers (256).
    pub hidden_dim: usize,
    /// Adam learning rate, actor and critic (3e-4).
    pub lr: f64,
    /// Discount (0.99).
    pub gamma: f64,
    /// Target-network Polyak rate (0.005).
    pub tau: f64,
    /// Target policy smoothing: noise std (0.2) and its clip (0.5), in units of max_action.
    pub policy_noise: f64,
    pub noise_clip: f64,
    /// Actor and target updates every this many critic updates (2).
    pub policy_freq: u64,
    /// The BC trade-off α (2.5): λ = α / mean|Q|.
    pub alpha: f64,
}

impl Default for Td3bcSettings {
    fn default() -> Self {
        Td3bcSettings {
            hidden_dim: 256,
            lr: 3e-4,
            gamma: 0.99,
            tau: 0.005,
            policy_noise: 0.2,
            noise_clip: 0.5,
            policy_freq: 2,
            alpha: 2.5,
        }
    }
}

/// Per-update losses (the actor's on the updates that step it).
pub struct Td3bcStats {
    pub critic_loss: Tensor<1>,
    pub actor_loss: Option<Tensor<1>>,
    /// On the actor's updates: the actor loss's terms, detached.
    pub actor_terms: Option<ActorTerms>,
}

/// What TD3+BC's actor loss −λ·mean Q1(s, π(s)) + mse(π(s), a) is made of: the Q scale λ
/// normalises by, and the behaviour-cloning error, apart.
pub struct ActorTerms {
    /// mean and max of Q1(s, π(s)) over the batch.
    pub q_mean: Tensor<1>,
    pub q_max: Tensor<1>,
    /// mse(π(s), a).
    pub bc: Tensor<1>,
}

/// The TD target y = r + γ·(1 − done)·min(Q̄1, Q̄2)(s', a') with the smoothed target action
/// a' = clip(π̄(s') + clip(σ·ε, ±c), ±1); untracked. The two target heads run side by side.
pub fn td_target(
    critic_target: &Critic,
    actor_target: &Actor,
    b: &StateBatch,
    s: &Td3bcSettings,
    noise: Tensor<2>,
) -> Tensor<2> {
    let smoothing = noise
        .mul_scalar(s.policy_noise)
        .clamp(-s.noise_clip, s.noise_clip);
    let next_action = (actor_target.mean(b.next_state.clone()) + smoothing).clamp(-1.0, 1.0);
    let (t1, t2) = critic_target.forward(b.next_state.clone(), next_action);
    (b.reward.clone() + b.not_done.clone() * t1.min_pair(t2).mul_scalar(s.gamma)).detach()
}

/// Each head's TD loss, (MSE(Q1(s, a), y), MSE(Q2(s, a), y)), y from [`td_target`] (no graph),
/// computed beside the online heads' forward passes (`Critic::forward` runs the heads side by
/// side). With no trunk and an untracked input, each loss has a graph of its own.
pub fn head_losses(
    critic: &Critic,
    critic_target: &Critic,
    actor_target: &Actor,
    b: &StateBatch,
    s: &Td3bcSettings,
    noise: Tensor<2>,
) -> (Tensor<1>, Tensor<1>) {
    let (y, (q1, q2)) = rayon::join(
        || td_target(critic_target, actor_target, b, s, noise),
        || critic.forward(b.state.clone(), b.action.clone()),
    );
    (mse(q1, y.clone()), mse(q2, y))
}

/// The critic's TD loss, the sum of [`head_losses`] as one graph.
pub fn critic_loss(
    critic: &Critic,
    critic_target: &Critic,
    actor_target: &Actor,
    b: &StateBatch,
    s: &Td3bcSettings,
    noise: Tensor<2>,
) -> Tensor<1> {
    let (l1, l2) = head_losses(critic, critic_target, actor_target, b, s, noise);
    l1 + l2
}

/// [`critic_loss`]'s value and its gradients, each head's backward pass on its own thread
/// ([`twin_head_grads`]): the same numbers bit for bit as `critic_loss(..).backward()`.
pub fn critic_loss_and_grads(
    critic: &Critic,
    critic_target: &Critic,
    actor_target: &Actor,
    b: &StateBatch,
    s: &Td3bcSettings,
    noise: Tensor<2>,
) -> (Tensor<1>, GradientsParams) {
    let (l1, l2) = head_losses(critic, critic_target, actor_target, b, s, noise);
    let loss = l1.clone().detach() + l2.clone().detach();
    (loss, twin_head_grads(critic, l1, l2))
}

/// The actor's TD3+BC loss; λ is detached.
pub fn actor_loss(actor: &Actor, critic: &Critic, b: &StateBatch, s: &Td3bcSettings) -> Tensor<1> {
    actor_loss_and_terms(actor, critic, b, s).0
}

/// The actor's TD3+BC loss and its terms (the same operations: the loss is bit for bit
/// [`actor_loss`]'s).
pub fn actor_loss_and_terms(
    actor: &Actor,
    critic: &Critic,
    b: &StateBatch,
    s: &Td3bcSettings,
) -> (Tensor<1>, ActorTerms) {
    let pi = actor.mean(b.state.clone());
    // Q1 alone (TD3's actor climbs Q1; Q2's output would be thrown away).
    let q = critic.q1.forward(critic.input(b.state.clone(), pi.clone()));
    let lambda = q.clone().abs().mean().detach().recip().mul_scalar(s.alpha);
    let q_mean = q.clone().mean();
    let bc = mse(pi, b.action.clone());
    let terms = ActorTerms {
        q_mean: q_mean.clone().detach(),
        q_max: q.detach().max(),
        bc: bc.clone().detach(),
    };
    (-(lambda * q_mean) + bc, terms)
}

/// Every float parameter of `m`, in visiting order.
fn param_values<M: burn::module::Module>(m: &M) -> Vec<f32> {
    struct Collect(Vec<f32>);
    impl burn::module::ModuleVisitor for Collect {
        fn visit_float<const D: usize>(&mut self, p: &burn::module::Param<Tensor<D>>) {
            let data = p.val().into_data().convert::<f32>();
            self.0
                .extend(data.try_to_vec::<f32>().expect("f32 after convert"));
        }
    }
    let mut c = Collect(Vec::new());
    m.visit(&mut c);
    c.0
}

/// Networks, targets, optimizers and settings: one TD3+BC agent.
pub struct Td3bc {
    pub actor: Trained<Actor>,
    pub critic: Trained<Critic>,
    actor_target: Target<Actor>,
    critic_target: Target<Critic>,
    pub settings: Td3bcSettings,
    /// Critic updates done (the actor steps when it is a multiple of `policy_freq`).
    pub updates: u64,
}

impl Td3bc {
    pub fn new(
        state_dim: usize,
        action_dim: usize,
        settings: Td3bcSettings,
        rng: &mut impl Rng,
        device: &Device,
    ) -> Self {
        let h = settings.hidden_dim;
        let actor = Actor {
            trunk: None,
            policy: mlp(&[state_dim, h, h, action_dim], rng, device),
        };
        let critic = Critic {
            trunk: None,
            q1: mlp(&[state_dim + action_dim, h, h, 1], rng, device),
            q2: mlp(&[state_dim + action_dim, h, h, 1], rng, device),
        };
        Td3bc {
            actor_target: Target::copy_of(&actor),
            critic_target: Target::copy_of(&critic),
            // TD3+BC uses PyTorch's Adam defaults (ε 1e-8).
            actor: Trained::new(actor, adam(1e-8), settings.lr),
            critic: Trained::new(critic, adam(1e-8), settings.lr),
            settings,
            updates: 0,
        }
    }

    /// The checkpoint's contents, once for saving and loading.
    pub fn parts(&mut self, p: &mut impl CheckpointParts) -> anyhow::Result<()> {
        p.trained("actor", &mut self.actor)?;
        p.trained("critic", &mut self.critic)?;
        p.target("actor_target", &[], &mut self.actor_target)?;
        p.target("critic_target", &[], &mut self.critic_target)
    }

    /// The target actor's parameters, flattened in visit order (for tests and diagnostics).
    pub fn actor_target_values(&self) -> Vec<f32> {
        param_values(&*self.actor_target)
    }

    /// The target critic's parameters, in visiting order (for tests of its Polyak mix).
    pub fn critic_target_values(&self) -> Vec<f32> {
        param_values(&*self.critic_target)
    }

    /// One update: the critic, and every `policy_freq`-th time the actor and both targets.
    /// `noise` is ε ~ N(0, 1) of the target policy smoothing, (B, A).
    pub fn update(&mut self, b: &StateBatch, noise: Tensor<2>) -> Td3bcStats {
        let s = self.settings;
        let (loss, g) = critic_loss_and_grads(
            &self.critic,
            &self.critic_target,
            &self.actor_target,
            b,
            &s,
            noise,
        );
        self.critic.step(g);
        self.updates += 1;
        let mut actor_loss_value = None;
        let mut actor_terms = None;
        if self.updates.is_multiple_of(s.policy_freq) {
            // The critic's target moves while the actor steps (they share nothing: the actor's
            // loss reads the online critic, as just stepped, untracked).
            let critic = detached_copy(&*self.critic);
            let critic_target = self.critic_target.take();
            let (actor_loss, critic_target) = rayon::join(
                || {
                    let (loss, terms) = actor_loss_and_terms(&self.actor, &critic, b, &s);
                    let mut grads = loss.backward();
                    let g = GradientsParams::from_module(&mut grads, &*self.actor);
                    (loss.detach(), terms, g)
                },
                || polyak(critic_target, &self.critic, s.tau),
            );
            let (loss, terms, g) = actor_loss;
            actor_terms = Some(terms);
            self.critic_target.put(critic_target);
            self.actor.step(g);
            self.actor_target.polyak_from(&self.actor, s.tau);
            actor_loss_value = Some(loss);
        }
        Td3bcStats {
            critic_loss: loss,
            actor_loss: actor_loss_value,
            actor_terms,
        }
    }
}

impl super::StateLearner for Td3bc {
    fn step(
        &mut self,
        batch: &StateBatch,
        rng: &mut rand_chacha::ChaCha8Rng,
        device: &Device,
    ) -> super::StepValues {
        let [b, a] = batch.action.dims();
        let stats = self.update(batch, normal_noise(rng, b, a, device));
        super::StepValues {
            critic_loss: scalar(stats.critic_loss),
            actor_loss: stats.actor_loss.map(scalar),
            actor_terms: stats
                .actor_terms
                .map(|t| [scalar(t.q_mean), scalar(t.q_max), scalar(t.bc)]),
            ..Default::default()
        }
    }
    fn policy_layers(&self) -> Vec<crate::behaviour::mlp::DenseLayer> {
        super::dense_layers(&self.actor.policy)
    }
    super::checkpoint_by_parts!();
}
