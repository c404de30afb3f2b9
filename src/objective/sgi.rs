//! SGI (Schwarzer et al. 2021) as the BPR paper adapts it to continuous control (its appendix
//! pseudocode "SGI Pretraining"): three signals train the encoder φ at once —
//! - self-prediction: a forward model on [φ(s_t), a_t] predicts the target encoder's φ̄(s_{t+1});
//!   error ‖φ̄(s_{t+1}) − ĥ‖₂, the target encoder an EMA of φ;
//! - an inverse model on [φ(s_t), φ̄(s_{t+1})] predicting a_t (the Inverse baseline's head);
//!   error ‖a_t − â_t‖₂;
//! - goal-conditioned RL: a FiLM goal conditioner z_g = R(FiLM(φ(s_t); ḡ)), ḡ = φ̄(goal), a
//!   TD3 twin critic Q(z_g, a) trained on the potential-based reward
//!   r = exp_distance(φ̄(s_{t+1}), ḡ) − exp_distance(φ(s_t), ḡ) with DrQ+BC's TD loss, and an
//!   actor trained with the TD3+BC loss (DrQ+BC "as the backbone", as the paper says).
//!
//! The encoder's loss is TD + forward error + backward error (means over the batch), one Adam
//! step over the encoder, the forward model, the inverse model, the goal conditioner and the
//! critic; then the actor's TD3+BC step on the re-encoded, detached state; then the EMA steps of
//! the target encoder and the target critic.
//!
//! Choices where the pseudocode is ambiguous (also in the closing note of the issue):
//! - **Goals**: for a sample at step t, a goal observation t + j steps later in the same
//!   episode, j uniform in 1..=(steps left in the episode), stacked and shifted like the other
//!   observations ("goals sampled from later frames of the same episode").
//! - **exp_distance(x, g) = exp(−‖x − g‖₂ / √D)**: D = 256 features in [−1, 1] (tanh), so the
//!   distance is divided by √D to make it an RMS difference in [0, 2]; without it exp(−‖·‖)
//!   underflows to ~0 for almost every pair and the reward carries no signal.
//! - **States in the reward and the TD target**: φ(s_t) (detached) for the reward as the
//!   pseudocode's `state`; the critic and the actor both see the goal-conditioned state — the
//!   pseudocode feeds the target critic and the actor unconditioned states, which would make the
//!   twin critic answer two different questions; here the target is Q̄(R(FiLM(φ̄(s_{t+1}); ḡ)), a')
//!   with a' from the actor on that state, and the actor acts on z_g.
//! - **λ** is TD3+BC's α / mean|Q| with α = 2.5 (DrQ+BC's); the actor's action is DrQ+BC's
//!   truncated-normal sample with σ = 0.2, clip 0.3 (a fixed σ: pretraining has no schedule);
//!   γ = 0.99, one-step transitions; the heads are DrQ+BC's (1024 hidden, no trunk: they read
//!   the 256-d features), the target critic's EMA 0.01 per update (DrQ+BC's).
//! - **Target encoder EMA**: `sgi_tau` per update (default 0.05, the rate CURL's key encoder
//!   uses here, so the two EMA targets move alike); SGI's own Atari setting does not transfer.
//! - **Forward model**: Linear(D + |A| → H) → ReLU → Linear(H → H) → ReLU, then the prediction
//!   head Linear(H → D), H = `predictor_hidden` (the paper: "a simple MLP network").

use super::contrastive::{Film, Residual};
use super::inverse::mean_distance;
use super::td3bc::{actor_loss, critic_loss, FeatureBatch};
use crate::model::heads::{Actor, Critic, HeadsConfig, Mlp};
use crate::model::params::{detached_copy, polyak};
use crate::model::{Encoder, Predictor};
use burn::module::Module;
use burn::optim::{GradientsParams, ModuleOptimizer};
use burn::tensor::activation::relu;
use burn::tensor::{Device, Tensor};
use rand::Rng;

/// γ of the goal-conditioned TD target.
pub const DISCOUNT: f64 = 0.99;
/// The actor's truncated-normal action noise (σ, clip).
pub const SIGMA: f64 = 0.2;
pub const CLIP: f64 = 0.3;
/// TD3+BC's α.
pub const ALPHA: f64 = 2.5;
/// The target critic's EMA rate per update.
pub const CRITIC_TAU: f64 = 0.01;
/// Hidden width of the actor and the twin critic (DrQ+BC's).
pub const RL_HIDDEN: usize = 1024;

/// exp(−‖x − g‖₂ / √D) per row, (B, 1).
pub fn exp_distance(x: Tensor<2>, g: Tensor<2>) -> Tensor<2> {
    let [_, d] = x.dims();
    (x - g)
        .square()
        .sum_dim(1)
        .sqrt()
        .div_scalar((d as f64).sqrt())
        .neg()
        .exp()
}

/// The potential-based goal reward exp_distance(s', g) − exp_distance(s, g), (B, 1).
pub fn goal_reward(state: Tensor<2>, next_state: Tensor<2>, goal: Tensor<2>) -> Tensor<2> {
    exp_distance(next_state, goal.clone()) - exp_distance(state, goal)
}

/// z_g = R(FiLM(z; g)): DRIML's FiLM block and residual block, conditioned on the goal.
#[derive(Module, Debug)]
pub struct GoalConditioner {
    pub film: Film,
    pub residual: Residual,
}

impl GoalConditioner {
    pub fn new(dim: usize, rng: &mut impl Rng, device: &Device) -> Self {
        GoalConditioner {
            film: Film::new(dim, dim, rng, device),
            residual: Residual::new(dim, rng, device),
        }
    }

    pub fn forward(&self, state: Tensor<2>, goal: Tensor<2>) -> Tensor<2> {
        self.residual.forward(self.film.forward(state, goal))
    }
}

/// One SGI batch: s_t, s_{t+1}, the goal observation, a_t, and the two action noises (TD
/// target, actor), all from the update's generator.
pub struct SgiBatch {
    pub obs: Tensor<4>,
    pub next_obs: Tensor<4>,
    pub goal_obs: Tensor<4>,
    pub action: Tensor<2>,
    pub noise_next: Tensor<2>,
    pub noise_actor: Tensor<2>,
}

/// The encoder's loss and its three parts, for the golden test and the metrics.
pub struct SgiLoss {
    pub total: Tensor<1>,
    pub td: Tensor<1>,
    pub forward: Tensor<1>,
    pub backward: Tensor<1>,
}

#[derive(Module, Debug)]
pub struct SgiModel {
    pub encoder: Encoder,
    /// EMA of `encoder`, never trained by the loss.
    pub target_encoder: Encoder,
    pub forward_net: Mlp,
    pub prediction: Mlp,
    pub inverse: Predictor,
    pub goal: GoalConditioner,
    pub critic: Critic,
    /// EMA of `critic`.
    pub critic_target: Critic,
    pub actor: Actor,
}

impl SgiModel {
    pub fn new(
        encoder: Encoder,
        feature_dim: usize,
        hidden: usize,
        action_dim: usize,
        rng: &mut impl Rng,
        device: &Device,
    ) -> Self {
        let (d, h) = (feature_dim, hidden);
        let heads = HeadsConfig {
            input_dim: d,
            trunk_dim: None,
            hidden_dim: RL_HIDDEN,
            action_dim,
        };
        let critic = Critic::new(&heads, rng, device);
        SgiModel {
            target_encoder: detached_copy(&encoder),
            encoder,
            forward_net: Mlp::new(&[d + action_dim, h, h], rng, device),
            prediction: Mlp::new(&[h, d], rng, device),
            inverse: Predictor::new(2 * d, h, action_dim, rng, device),
            goal: GoalConditioner::new(d, rng, device),
            critic_target: detached_copy(&critic),
            critic,
            actor: Actor::new(&heads, rng, device),
        }
    }

    /// The encoder's loss on features: z = φ(s_t) (tracked), z̄' = φ̄(s_{t+1}) and ḡ = φ̄(goal)
    /// (untracked targets).
    pub fn loss_on_features(
        &self,
        z: Tensor<2>,
        next_target: Tensor<2>,
        goal_target: Tensor<2>,
        action: Tensor<2>,
        noise_next: Tensor<2>,
    ) -> SgiLoss {
        let (next_target, goal_target) = (next_target.detach(), goal_target.detach());
        let predicted_next = self.prediction.forward(relu(
            self.forward_net
                .forward(Tensor::cat(vec![z.clone(), action.clone()], 1)),
        ));
        let forward = mean_distance(next_target.clone(), predicted_next);
        let predicted_action = self
            .inverse
            .forward(Tensor::cat(vec![z.clone(), next_target.clone()], 1));
        let backward = mean_distance(action.clone(), predicted_action);
        let [b, _] = z.dims();
        let reward = goal_reward(z.clone().detach(), next_target.clone(), goal_target.clone());
        let batch = FeatureBatch {
            features: self.goal.forward(z, goal_target.clone()),
            next_features: self.goal.forward(next_target, goal_target).detach(),
            action,
            reward,
            discount: Tensor::<2>::ones([b, 1], &noise_next.device()).mul_scalar(DISCOUNT),
            pixels: None,
        };
        // The TD target uses the actor's action detached: an untracked copy builds no graph.
        let td = critic_loss(
            &self.critic,
            &self.critic_target,
            &detached_copy(&self.actor),
            &batch,
            SIGMA,
            CLIP,
            noise_next,
        )
        .loss;
        SgiLoss {
            total: td.clone() + forward.clone() + backward.clone(),
            td,
            forward,
            backward,
        }
    }

    /// One SGI update (see the header): the encoder's step, the actor's step, the EMA steps.
    /// Returns the model and the encoder's loss.
    pub fn update(
        mut self,
        optim: &mut ModuleOptimizer,
        lr: f64,
        target_tau: f64,
        batch: SgiBatch,
    ) -> (Self, Tensor<1>) {
        // The targets φ̄(s_{t+1}) and φ̄(goal): the target encoder only moves in the EMA step
        // at the end, so both steps use the same values.
        let next_target = self.target_encoder.forward(batch.next_obs).detach();
        let goal_target = self.target_encoder.forward(batch.goal_obs).detach();
        let loss = self
            .loss_on_features(
                self.encoder.forward(batch.obs.clone()),
                next_target,
                goal_target.clone(),
                batch.action.clone(),
                batch.noise_next,
            )
            .total;
        // The actor is not in this graph, so this step leaves it as it is.
        let grads = GradientsParams::from_grads(loss.backward(), &self);
        self = optim.step(lr, self, grads);
        let z_g = self
            .goal
            .forward(self.encoder.forward(batch.obs).detach(), goal_target)
            .detach();
        // The actor climbs the critic without training it (an untracked copy computes no
        // gradient for the critic's weights).
        let (actor_objective, _) = actor_loss(
            &self.actor,
            &detached_copy(&self.critic),
            z_g,
            batch.action,
            SIGMA,
            CLIP,
            ALPHA,
            batch.noise_actor,
        );
        let grads = GradientsParams::from_grads(actor_objective.backward(), &self.actor);
        self.actor = optim.step(lr, self.actor, grads);
        self.target_encoder = polyak(self.target_encoder, &self.encoder, target_tau);
        self.critic_target = polyak(self.critic_target, &self.critic, CRITIC_TAU);
        (self, loss.detach())
    }
}

/// SGI as a pretraining objective: (s_t, a_t, s_{t+1}) pairs plus a goal later in each
/// sample's episode and the TD target's and the actor's action noise; [`SgiModel::update`].
pub struct SgiObjective {
    model: super::Moving<SgiModel>,
    lr: f64,
    tau: f64,
}

impl SgiObjective {
    pub fn new(
        s: &super::ObjectiveSettings,
        enc: &crate::model::EncoderConfig,
        action_dim: usize,
        rng: &mut impl Rng,
        device: &Device,
    ) -> Self {
        let encoder = crate::model::Encoder::new(enc, rng, device);
        let model = SgiModel::new(
            encoder,
            enc.feature_dim,
            s.predictor_hidden,
            action_dim,
            rng,
            device,
        );
        SgiObjective {
            model: super::Moving::new(model),
            lr: s.lr,
            tau: s.sgi_tau,
        }
    }
}

impl<'s> super::PretrainObjective<super::BatchSource<'s>> for SgiObjective {
    fn update(
        &mut self,
        source: &super::BatchSource,
        rng: &mut rand_chacha::ChaCha8Rng,
        optim: &mut ModuleOptimizer,
    ) -> Tensor<1> {
        let (store, b, pad) = (source.store, source.batch_size, source.pad);
        let ahead = super::Objective::Sgi.ahead().expect("a time pair");
        let (obs, next_obs, action, ids) = source.time_pair(rng, ahead);
        // The goals: a later observation of each sample's episode (the header), drawn after
        // the pair so the pair's draws match the other time-pairing objectives'.
        let goal_ahead: Vec<usize> = ids
            .iter()
            .map(|&k| rng.random_range(1..=store.steps_left(k)))
            .collect();
        let shifts = source
            .augment
            .then(|| crate::data::sample_shifts(rng, b, pad));
        let a = store.action_dim();
        let batch = SgiBatch {
            obs,
            next_obs,
            goal_obs: source.pixels(&store.obs_ahead(&ids, &goal_ahead, shifts.as_deref(), pad)),
            action,
            noise_next: crate::model::heads::normal_noise(rng, b, a, source.device),
            noise_actor: crate::model::heads::normal_noise(rng, b, a, source.device),
        };
        let (lr, tau) = (self.lr, self.tau);
        self.model.update(|m| m.update(optim, lr, tau, batch))
    }
    super::moving_model_objective!();
}
