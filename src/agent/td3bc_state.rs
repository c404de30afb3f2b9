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

use crate::model::heads::{
    detached_copy, mse, polyak, polyak_in_place, twin_head_grads, Actor, Critic, Mlp,
};
use crate::model::init::fan_in_uniform_linear;
use crate::optim::{adam, step_in_place};
use burn::optim::{GradientsParams, ModuleOptimizer};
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

/// One batch of transitions, (B, ·) each; `not_done` = 1 − terminal.
pub struct StateBatch {
    pub state: Tensor<2>,
    pub action: Tensor<2>,
    pub reward: Tensor<2>,
    pub next_state: Tensor<2>,
    pub not_done: Tensor<2>,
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

/// A 2×`hidden` ReLU MLP with PyTorch's default init.
fn mlp(dims: &[usize], rng: &mut impl Rng, device: &Device) -> Mlp {
    Mlp::from_dims(dims, |i, o| fan_in_uniform_linear(i, o, rng, device))
}

/// Networks, targets, optimizers and settings: one TD3+BC agent.
pub struct Td3bc {
    pub actor: Actor,
    pub critic: Critic,
    actor_target: Actor,
    critic_target: Critic,
    actor_opt: ModuleOptimizer,
    critic_opt: ModuleOptimizer,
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
            actor_target: detached_copy(&actor),
            critic_target: detached_copy(&critic),
            actor,
            critic,
            // TD3+BC uses PyTorch's Adam defaults (ε 1e-8).
            actor_opt: adam(1e-8),
            critic_opt: adam(1e-8),
            settings,
            updates: 0,
        }
    }

    /// Networks, targets and optimizer states into a checkpoint folder.
    pub fn save(&self, dir: &std::path::Path) -> anyhow::Result<()> {
        use crate::checkpoint::{save_module, save_optim};
        save_module(&self.actor, dir, "actor")?;
        save_module(&self.critic, dir, "critic")?;
        save_module(&self.actor_target, dir, "actor_target")?;
        save_module(&self.critic_target, dir, "critic_target")?;
        save_optim(&self.actor_opt, dir, "actor")?;
        save_optim(&self.critic_opt, dir, "critic")
    }

    /// What [`Td3bc::save`] wrote (the update count is the caller's to restore).
    pub fn load(mut self, dir: &std::path::Path) -> anyhow::Result<Self> {
        use crate::checkpoint::{load_module, load_optim};
        self.actor = load_module(self.actor, dir, "actor")?;
        self.critic = load_module(self.critic, dir, "critic")?;
        self.actor_target = detached_copy(&load_module(self.actor_target, dir, "actor_target")?);
        self.critic_target = detached_copy(&load_module(self.critic_target, dir, "critic_target")?);
        self.actor_opt = load_optim(self.actor_opt, dir, "actor")?;
        self.critic_opt = load_optim(self.critic_opt, dir, "critic")?;
        Ok(self)
    }

    /// The target actor's parameters, flattened in visit order (for tests and diagnostics).
    pub fn actor_target_values(&self) -> Vec<f32> {
        param_values(&self.actor_target)
    }

    /// The target critic's parameters, in visiting order (for tests of its Polyak mix).
    pub fn critic_target_values(&self) -> Vec<f32> {
        param_values(&self.critic_target)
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
        step_in_place(
            &mut self.critic_opt,
            s.lr,
            &mut self.critic,
            Critic::empty(),
            g,
        );
        self.updates += 1;
        let mut actor_loss_value = None;
        let mut actor_terms = None;
        if self.updates.is_multiple_of(s.policy_freq) {
            // The critic's target moves while the actor steps (they share nothing: the actor's
            // loss reads the online critic, as just stepped, untracked).
            let critic = detached_copy(&self.critic);
            let critic_target = std::mem::replace(&mut self.critic_target, Critic::empty());
            let (actor_loss, critic_target) = rayon::join(
                || {
                    let (loss, terms) = actor_loss_and_terms(&self.actor, &critic, b, &s);
                    let mut grads = loss.backward();
                    let g = GradientsParams::from_module(&mut grads, &self.actor);
                    (loss.detach(), terms, g)
                },
                || polyak(critic_target, &self.critic, s.tau),
            );
            let (loss, terms, g) = actor_loss;
            actor_terms = Some(terms);
            self.critic_target = critic_target;
            step_in_place(
                &mut self.actor_opt,
                s.lr,
                &mut self.actor,
                Actor::empty(),
                g,
            );
            polyak_in_place(&mut self.actor_target, &self.actor, s.tau, Actor::empty());
            actor_loss_value = Some(loss);
        }
        Td3bcStats {
            critic_loss: loss,
            actor_loss: actor_loss_value,
            actor_terms,
        }
    }
}
