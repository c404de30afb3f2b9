//! TD3+BC's losses on features — DrQ+BC's update (V-D4RL's TD3+BC on pixels) and the
//! goal-conditioned RL inside SGI's pretraining (`sgi.rs`).
//!
//! Critic: y = r_n + γ^n · min(Q̄1, Q̄2)(h', a'), a' ~ TruncNormal(π(h'), σ, clip) from the
//! target critic; loss = MSE(Q1(h, a), y) + MSE(Q2(h, a), y).
//! Actor (on detached features): â ~ TruncNormal(π(h), σ, clip) (a noisy sample, as V-D4RL);
//! Q = min(Q1, Q2)(h, â); λ = α / mean|Q| (detached); loss = −λ·mean(Q) + MSE(â, a_data).

use crate::model::heads::{mse, sample_action, Actor, Critic};
use burn::tensor::Tensor;

/// One batch on the heads' side: features of obs and next obs, and the n-step transition.
#[derive(Clone, Debug)]
pub struct FeatureBatch {
    pub features: Tensor<2>,
    pub next_features: Tensor<2>,
    pub action: Tensor<2>,
    /// (B, 1).
    pub reward: Tensor<2>,
    /// γ^n · Π discounts, (B, 1).
    pub discount: Tensor<2>,
    /// Co-training only: the (augmented) observations and next observations the features were
    /// encoded from, so that the agent's heads can read them re-encoded after the encoder's
    /// BPR step, as the paper's co-training pseudocode does.
    pub pixels: Option<(Tensor<4>, Option<Tensor<4>>)>,
}

/// The critic's TD loss and Q1's mean on the batch.
pub struct CriticLoss {
    pub loss: Tensor<1>,
    pub q1: Tensor<2>,
    pub q2: Tensor<2>,
}

/// The TD target, with no gradient to anything.
pub fn td_target(
    target: &Critic,
    actor: &Actor,
    batch: &FeatureBatch,
    sigma: f64,
    clip: f64,
    noise_next: Tensor<2>,
) -> Tensor<2> {
    let next = batch.next_features.clone().detach();
    let next_action = sample_action(actor.mean(next.clone()), sigma, clip, noise_next).detach();
    let (t1, t2) = target.forward(next, next_action);
    (batch.reward.clone() + batch.discount.clone() * t1.min_pair(t2)).detach()
}

pub fn critic_loss(
    critic: &Critic,
    target: &Critic,
    actor: &Actor,
    batch: &FeatureBatch,
    sigma: f64,
    clip: f64,
    noise_next: Tensor<2>,
) -> CriticLoss {
    let y = td_target(target, actor, batch, sigma, clip, noise_next);
    let (q1, q2) = critic.forward(batch.features.clone(), batch.action.clone());
    let loss = mse(q1.clone(), y.clone()) + mse(q2.clone(), y);
    CriticLoss { loss, q1, q2 }
}

/// The actor's loss and the λ it used.
#[allow(clippy::too_many_arguments)]
pub fn actor_loss(
    actor: &Actor,
    critic: &Critic,
    features: Tensor<2>,
    action: Tensor<2>,
    sigma: f64,
    clip: f64,
    alpha: f64,
    noise: Tensor<2>,
) -> (Tensor<1>, Tensor<1>) {
    let features = features.detach();
    let sampled = sample_action(actor.mean(features.clone()), sigma, clip, noise);
    let (q1, q2) = critic.forward(features, sampled.clone());
    let q = q1.min_pair(q2);
    let lambda = q.clone().abs().mean().detach().recip().mul_scalar(alpha);
    let loss = -(lambda.clone() * q.mean()) + mse(sampled, action);
    (loss, lambda)
}
