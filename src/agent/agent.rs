//! The agent: its networks, optimizers and hyperparameters, bound when it is built, and one
//! update in V-D4RL's order — critic (and, from scratch, the encoder through the critic loss),
//! then the actor on the updated critic, then the target critic's Polyak step.
//!
//! `update(batch, step, rng)` is all a training loop calls; the σ of the exploration schedule
//! comes from the step, the action noise from the update's own generator, so the same seed gives
//! the same update on any backend.

use super::config::AgentConfig;
use super::drqcql::{self, CqlNoise, CqlSettings};
use super::{bc, Actor, Algo, Critic, HeadsConfig};

use crate::model::heads::{
    detached_copy, mse, normal_noise, polyak, twin_head_grads, uniform_noise, SigmaSchedule,
};
use crate::model::params::Target;
use crate::model::params::{CheckpointParts, LoadParts, SaveParts};
use crate::model::{Encoder, EncoderConfig, Predictor};
use crate::objective::td3bc::{self, CriticLoss, FeatureBatch};
use crate::optim::Trained;
use crate::rng::{rng_for, stream};
use anyhow::Result;
use burn::optim::GradientsParams;
use burn::tensor::{Device, Tensor};
use serde::{Deserialize, Serialize};
use std::path::Path;

/// Where the heads' features come from.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ReprKind {
    /// The pretrained 256-d encoder, frozen.
    Frozen,
    /// The pretrained convolutions, frozen; each head trains its own trunk.
    FrozenConv,
    /// A fresh encoder trained by the critic loss (V-D4RL's DrQ+BC).
    Scratch,
    /// A fresh encoder trained by the BPR loss in the same update as the agent (the BPR
    /// paper's co-training): the heads read its 256-d features detached, so neither the actor's
    /// nor the critic's gradient reaches it.
    Cotrain,
}

impl ReprKind {
    pub fn heads(self, enc: &EncoderConfig, cfg: &AgentConfig, action_dim: usize) -> HeadsConfig {
        let (input_dim, trunk_dim) = match self {
            ReprKind::Frozen | ReprKind::Cotrain => (enc.feature_dim, None),
            _ => (enc.repr_dim(), Some(cfg.trunk_dim)),
        };
        HeadsConfig {
            input_dim,
            trunk_dim,
            hidden_dim: cfg.hidden_dim,
            action_dim,
        }
    }
    /// The encoder takes no gradient from the agent's losses.
    pub fn frozen(self) -> bool {
        self != ReprKind::Scratch
    }
}

/// Features of raw pixels for the heads; frozen encoders give detached features.
pub fn features(encoder: &Encoder, kind: ReprKind, pixels: Tensor<4>) -> Tensor<2> {
    match kind {
        ReprKind::Frozen => encoder.forward(pixels).detach(),
        ReprKind::FrozenConv => encoder.conv_features(pixels).detach(),
        ReprKind::Scratch => encoder.conv_features(pixels),
        // Tracked: the agent's update trains the encoder on them with the BPR loss, and hands
        // the heads a detached copy.
        ReprKind::Cotrain => encoder.forward(pixels),
    }
}

/// The heads' features of raw pixel bytes (B, C, S, S): for a frozen encoder computed without
/// a graph straight from the bytes; from scratch through a pixel tensor, with gradient.
pub fn features_of_bytes(
    encoder: &Encoder,
    kind: ReprKind,
    bytes: &[u8],
    shape: [usize; 4],
    device: &Device,
) -> Tensor<2> {
    match kind {
        ReprKind::Frozen => encoder.features_of_bytes(bytes, shape, device),
        ReprKind::FrozenConv => encoder.conv_features_of_bytes(bytes, shape, device),
        ReprKind::Scratch | ReprKind::Cotrain => features(
            encoder,
            kind,
            crate::data::tensors::pixels(bytes, shape, device),
        ),
    }
}

/// Per-update statistics as tensors (read back only when logged).
pub struct UpdateStats {
    pub critic_loss: Option<Tensor<1>>,
    pub actor_loss: Tensor<1>,
    pub q_mean: Option<Tensor<1>>,
    pub lambda: Option<Tensor<1>>,
    pub sigma: f64,
    /// Co-training: the BPR loss that trained the encoder in this update.
    pub bpr_loss: Option<Tensor<1>>,
}

/// The action noise of one update, drawn on the CPU from the update's generator.
pub struct UpdateNoise {
    pub next: Tensor<2>,
    pub actor: Tensor<2>,
    pub cql: Option<CqlNoise>,
}

impl UpdateNoise {
    pub fn draw(
        rng: &mut impl rand::Rng,
        b: usize,
        a: usize,
        cql_samples: Option<usize>,
        device: &Device,
    ) -> Self {
        let next = normal_noise(rng, b, a, device);
        let actor = normal_noise(rng, b, a, device);
        let cql = cql_samples.map(|k| CqlNoise {
            random_actions: uniform_noise(rng, b * k, a, -1.0, 1.0, device),
            current: normal_noise(rng, b * k, a, device),
            next: normal_noise(rng, b * k, a, device),
        });
        UpdateNoise { next, actor, cql }
    }
}

/// The agent's hyperparameters, bound at construction.
#[derive(Clone, Debug)]
struct Settings {
    lr: f64,
    tau: f64,
    alpha: f64,
    sigma: SigmaSchedule,
    sigma_clip: f64,
    cql: Option<CqlSettings>,
}

/// The trainable parts of an agent, their optimizers and settings.
pub struct Agent {
    pub kind: ReprKind,
    pub algo: Algo,
    pub encoder: Trained<Encoder>,
    pub actor: Trained<Actor>,
    pub critic: Trained<Critic>,
    pub target: Target<Critic>,
    action_dim: usize,
    settings: Settings,
    /// Co-training: BPR's action predictor on the encoder's features, and its optimizer.
    cotrain: Option<Trained<Predictor>>,
    device: Device,
}

impl Agent {
    /// Heads initialised from the run seed; a frozen encoder is taken out of the graph.
    pub fn new(
        kind: ReprKind,
        encoder: Encoder,
        heads: &HeadsConfig,
        cfg: &AgentConfig,
        device: &Device,
    ) -> Self {
        let mut rng = rng_for(cfg.seed, stream::INIT, 1);
        let actor = Actor::new(heads, &mut rng, device);
        let critic = Critic::new(heads, &mut rng, device);
        let target = Target::copy_of(&critic);
        let encoder = if kind.frozen() && kind != ReprKind::Cotrain {
            detached_copy(&encoder)
        } else {
            encoder
        };
        let adam = || crate::optim::adam(cfg.adam_eps);
        let cotrain = (kind == ReprKind::Cotrain).then(|| {
            let mut rng = rng_for(cfg.seed, stream::INIT, 2);
            let p = Predictor::new(heads.input_dim, 256, heads.action_dim, &mut rng, device);
            Trained::new(p, adam(), cfg.lr)
        });
        Agent {
            kind,
            algo: cfg.algo,
            encoder: Trained::new(encoder, adam(), cfg.lr),
            actor: Trained::new(actor, adam(), cfg.lr),
            critic: Trained::new(critic, adam(), cfg.lr),
            target,
            action_dim: heads.action_dim,
            settings: Settings {
                lr: cfg.lr,
                tau: cfg.tau,
                alpha: cfg.alpha,
                sigma: cfg.sigma,
                sigma_clip: cfg.sigma_clip,
                cql: (cfg.algo == Algo::Drqcql).then_some(cfg.cql),
            },
            cotrain,
            device: device.clone(),
        }
    }

    /// The noise one update of a batch of `b` samples draws.
    pub fn draw_noise(&self, rng: &mut impl rand::Rng, b: usize) -> UpdateNoise {
        let cql_samples = self.settings.cql.map(|c| c.num_samples);
        UpdateNoise::draw(rng, b, self.action_dim, cql_samples, &self.device)
    }

    /// The losses of one update at `step` (no parameter change): what the golden tests check.
    pub fn losses(&self, batch: &FeatureBatch, step: u64, noise: UpdateNoise) -> UpdateStats {
        let sigma = self.settings.sigma.at(step);
        match self.algo {
            Algo::Bc => UpdateStats {
                critic_loss: None,
                actor_loss: self.bc_loss(batch, sigma, noise.actor),
                q_mean: None,
                lambda: None,
                sigma,
                bpr_loss: None,
            },
            Algo::Drqbc | Algo::Drqcql => {
                let c = self.critic_loss(batch, sigma, noise.next, noise.cql);
                let (actor_loss, lambda) = self.actor_loss(batch, sigma, noise.actor);
                UpdateStats {
                    critic_loss: Some(c.loss),
                    actor_loss,
                    q_mean: Some(c.q1.mean()),
                    lambda,
                    sigma,
                    bpr_loss: None,
                }
            }
        }
    }

    fn bc_loss(&self, batch: &FeatureBatch, sigma: f64, noise: Tensor<2>) -> Tensor<1> {
        bc::actor_loss(
            &self.actor,
            batch.features.clone(),
            batch.action.clone(),
            sigma,
            self.settings.sigma_clip,
            noise,
        )
    }

    fn critic_loss(
        &self,
        batch: &FeatureBatch,
        sigma: f64,
        next: Tensor<2>,
        cql: Option<CqlNoise>,
    ) -> CriticLoss {
        let clip = self.settings.sigma_clip;
        // The critic loss only uses the actor's actions detached: an untracked copy builds no
        // graph for them.
        let actor = detached_copy(&*self.actor);
        match (&self.settings.cql, cql) {
            (Some(settings), Some(noise)) => drqcql::critic_loss(
                &self.critic,
                &self.target,
                &actor,
                batch,
                sigma,
                clip,
                settings,
                next,
                noise,
            ),
            _ => td3bc::critic_loss(&self.critic, &self.target, &actor, batch, sigma, clip, next),
        }
    }

    fn actor_loss(
        &self,
        batch: &FeatureBatch,
        sigma: f64,
        noise: Tensor<2>,
    ) -> (Tensor<1>, Option<Tensor<1>>) {
        let clip = self.settings.sigma_clip;
        // The actor climbs the critic without training it: an untracked critic passes the
        // gradient to the action and computes none for its own weights.
        let critic = detached_copy(&*self.critic);
        match self.algo {
            Algo::Drqcql => (
                drqcql::actor_loss(
                    &self.actor,
                    &critic,
                    batch.features.clone(),
                    sigma,
                    clip,
                    noise,
                ),
                None,
            ),
            _ => {
                let (loss, lambda) = td3bc::actor_loss(
                    &self.actor,
                    &critic,
                    batch.features.clone(),
                    batch.action.clone(),
                    sigma,
                    clip,
                    self.settings.alpha,
                    noise,
                );
                (loss, Some(lambda))
            }
        }
    }

    /// One gradient update of every trainable part at `step`, its noise drawn from `rng`.
    pub fn update(
        &mut self,
        batch: &FeatureBatch,
        step: u64,
        rng: &mut impl rand::Rng,
    ) -> UpdateStats {
        let noise = self.draw_noise(rng, batch.action.dims()[0]);
        let sigma = self.settings.sigma.at(step);
        let lr = self.settings.lr;
        let train_encoder = !self.kind.frozen();
        // Co-training: one BPR step on the encoder (and its predictor) from this batch's
        // tracked features, then the agent's update on the observations re-encoded by the
        // updated encoder (detached), as the paper's pseudocode orders it; a batch without
        // its pixels gives the heads the features from before the step (detached).
        let (bpr_loss, detached);
        let batch = if let Some(mut predictor) = self.cotrain.take() {
            let loss = crate::objective::bpr_loss(
                predictor.forward(batch.features.clone()),
                batch.action.clone(),
            );
            let mut grads = loss.backward();
            let g = GradientsParams::from_module(&mut grads, &*self.encoder);
            self.encoder.step_at(lr, g);
            let g = GradientsParams::from_module(&mut grads, &*predictor);
            predictor.step_at(lr, g);
            self.cotrain = Some(predictor);
            bpr_loss = Some(loss.detach());
            let (features, next_features) = match &batch.pixels {
                Some((obs, next)) => {
                    let features = self.encoder.forward(obs.clone()).detach();
                    let next_features = match next {
                        Some(n) => self.encoder.forward(n.clone()).detach(),
                        None => features.clone(),
                    };
                    (features, next_features)
                }
                None => (
                    batch.features.clone().detach(),
                    batch.next_features.clone().detach(),
                ),
            };
            detached = FeatureBatch {
                features,
                next_features,
                action: batch.action.clone(),
                reward: batch.reward.clone(),
                discount: batch.discount.clone(),
                pixels: None,
            };
            &detached
        } else {
            bpr_loss = None;
            batch
        };
        let mut stats = self.update_heads(batch, sigma, lr, train_encoder, noise);
        stats.bpr_loss = bpr_loss;
        stats
    }

    fn update_heads(
        &mut self,
        batch: &FeatureBatch,
        sigma: f64,
        lr: f64,
        train_encoder: bool,
        noise: UpdateNoise,
    ) -> UpdateStats {
        match self.algo {
            Algo::Bc => {
                let loss = self.bc_loss(batch, sigma, noise.actor);
                let mut grads = loss.backward();
                let actor_grads = GradientsParams::from_module(&mut grads, &*self.actor);
                self.actor.step_at(lr, actor_grads);
                if train_encoder {
                    let g = GradientsParams::from_module(&mut grads, &*self.encoder);
                    self.encoder.step_at(lr, g);
                }
                UpdateStats {
                    critic_loss: None,
                    actor_loss: loss,
                    q_mean: None,
                    lambda: None,
                    sigma,
                    bpr_loss: None,
                }
            }
            // Heads with no trunk on untracked features (a frozen or cached encoder): the two
            // Q heads' passes and the target's Polyak step run beside each other.
            Algo::Drqbc
                if !train_encoder
                    && self.critic.trunk.is_none()
                    && !batch.features.is_require_grad() =>
            {
                self.update_untracked_drqbc(batch, sigma, lr, noise)
            }
            Algo::Drqbc | Algo::Drqcql => {
                let c = self.critic_loss(batch, sigma, noise.next, noise.cql);
                let mut grads = c.loss.backward();
                let critic_grads = GradientsParams::from_module(&mut grads, &*self.critic);
                self.critic.step_at(lr, critic_grads);
                if train_encoder {
                    let g = GradientsParams::from_module(&mut grads, &*self.encoder);
                    self.encoder.step_at(lr, g);
                }
                let (actor_loss, lambda) = self.actor_loss(batch, sigma, noise.actor);
                let mut grads = actor_loss.backward();
                let actor_grads = GradientsParams::from_module(&mut grads, &*self.actor);
                self.actor.step_at(lr, actor_grads);
                let tau = self.settings.tau;
                self.target.polyak_from(&self.critic, tau);
                UpdateStats {
                    critic_loss: Some(c.loss.detach()),
                    actor_loss: actor_loss.detach(),
                    q_mean: Some(c.q1.mean().detach()),
                    lambda,
                    sigma,
                    bpr_loss: None,
                }
            }
        }
    }

    /// DrQ+BC's update of heads with no trunk on untracked features, on two threads: the TD
    /// target beside the online heads' forward passes, each head's backward pass on its own
    /// (`heads::twin_head_grads`), then the actor's step beside the target's Polyak step (the
    /// actor reads the stepped critic, untracked). The same numbers bit for bit as the
    /// single-graph update in `update_heads`.
    fn update_untracked_drqbc(
        &mut self,
        batch: &FeatureBatch,
        sigma: f64,
        lr: f64,
        noise: UpdateNoise,
    ) -> UpdateStats {
        let clip = self.settings.sigma_clip;
        let actor = detached_copy(&*self.actor);
        let (y, (q1, q2)) = rayon::join(
            || td3bc::td_target(&self.target, &actor, batch, sigma, clip, noise.next),
            || {
                self.critic
                    .forward(batch.features.clone(), batch.action.clone())
            },
        );
        let q_mean = q1.clone().mean().detach();
        let (l1, l2) = (mse(q1, y.clone()), mse(q2, y));
        let critic_loss = l1.clone().detach() + l2.clone().detach();
        let grads = twin_head_grads(&self.critic, l1, l2);
        self.critic.step_at(lr, grads);
        let target = self.target.take();
        let this = &*self;
        let ((actor_loss, lambda, actor_grads), target) = rayon::join(
            || {
                let (loss, lambda) = this.actor_loss(batch, sigma, noise.actor);
                let mut grads = loss.backward();
                let g = GradientsParams::from_module(&mut grads, &*this.actor);
                (loss.detach(), lambda, g)
            },
            || polyak(target, &this.critic, this.settings.tau),
        );
        self.target.put(target);
        self.actor.step_at(lr, actor_grads);
        UpdateStats {
            critic_loss: Some(critic_loss),
            actor_loss,
            q_mean: Some(q_mean),
            lambda,
            sigma,
            bpr_loss: None,
        }
    }

    /// Features of `features` at the representation's penultimate layer that ζ is measured on:
    /// the critic's (Q1's last hidden layer on state-action pairs), or the actor's for BC.
    pub fn penultimate(&self, features: Tensor<2>, action: Tensor<2>) -> Tensor<2> {
        match self.algo {
            Algo::Bc => self
                .actor
                .policy
                .penultimate(crate::model::heads::apply_trunk(
                    &self.actor.trunk,
                    features,
                )),
            _ => self.critic.penultimate(features, action),
        }
    }

    /// The checkpoint's contents, once for saving and loading: the heads, the target (older
    /// checkpoints called it `target`), the encoder when it trains, co-training's predictor.
    pub fn parts(&mut self, p: &mut impl CheckpointParts) -> Result<()> {
        p.trained("actor", &mut self.actor)?;
        p.trained("critic", &mut self.critic)?;
        p.target("critic_target", &["target"], &mut self.target)?;
        if !self.kind.frozen() || self.cotrain.is_some() {
            p.trained("encoder", &mut self.encoder)?;
        }
        if let Some(predictor) = &mut self.cotrain {
            p.trained("predictor", predictor)?;
        }
        Ok(())
    }

    pub fn save(&mut self, dir: &Path) -> Result<()> {
        self.parts(&mut SaveParts(dir))
    }

    pub fn load(mut self, dir: &Path) -> Result<Self> {
        self.parts(&mut LoadParts(dir))?;
        Ok(self)
    }
}
