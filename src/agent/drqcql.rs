//! DrQ+CQL — V-D4RL's CQL(H) without the Lagrange multiplier, on DrQ features.
//!
//! Critic loss per head = the TD loss of DrQ+BC (n = 1 by default) plus
//! w·(T·logsumexp([Q(h, a_rand) ×10, Q(h, a_data), Q(h, π(h')) ×10, Q(h, π(h)) ×10] / T) − Q(h, a_data)),
//! averaged over the batch, with w = min_q_weight (10) and T = 1; random actions are uniform in
//! [−1, 1], policy actions are truncated-normal samples without gradient, and every action is
//! scored at the current features h. Actor: −mean(min(Q1, Q2)(h, â)), no BC term.

use crate::model::heads::{logsumexp, repeat_rows, sample_action, Actor, Critic};
use crate::objective::td3bc::{critic_loss as td_loss, CriticLoss, FeatureBatch};
use burn::tensor::Tensor;

/// The CQL settings.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct CqlSettings {
    pub min_q_weight: f64,
    pub temperature: f64,
    pub num_samples: usize,
}

/// Noise for the sampled actions: uniform random actions and the normal draws of the policy
/// samples at h and h', each (B·num_samples, A).
pub struct CqlNoise {
    pub random_actions: Tensor<2>,
    pub current: Tensor<2>,
    pub next: Tensor<2>,
}

/// The two heads' CQL penalties (each a scalar), given the data Q values.
///
/// Every sampled action is scored at the sample's own features, so the features' trunk output
/// (and the policy's mean) is computed once per sample and repeated, not recomputed for each of
/// the 3·k actions — the same function as repeating the features first, at a fraction of the
/// cost when the features are 39200-d conv maps.
#[allow(clippy::too_many_arguments)]
pub fn cql_penalty(
    critic: &Critic,
    actor: &Actor,
    batch: &FeatureBatch,
    q_data: (Tensor<2>, Tensor<2>),
    sigma: f64,
    clip: f64,
    s: &CqlSettings,
    noise: CqlNoise,
) -> (Tensor<1>, Tensor<1>) {
    let [b, _] = batch.features.dims();
    let k = s.num_samples;
    let mean_curr = repeat_rows(actor.mean(batch.features.clone().detach()), k);
    let mean_next = repeat_rows(actor.mean(batch.next_features.clone().detach()), k);
    let a_curr = sample_action(mean_curr, sigma, clip, noise.current).detach();
    let a_next = sample_action(mean_next, sigma, clip, noise.next).detach();
    // One pass of the heads over [random; π(h'); π(h)] actions, each at its sample's h.
    let z = repeat_rows(critic.embed(batch.features.clone()), k);
    let actions = Tensor::cat(vec![noise.random_actions, a_next, a_curr], 0);
    let (q1, q2) = critic.heads(Tensor::cat(vec![z.clone(), z.clone(), z], 0), actions);
    let split = |q: Tensor<2>| {
        let parts = q.chunk(3, 0);
        let mut it = parts.into_iter().map(|p| p.reshape([b, k]));
        (
            it.next().expect("3 parts"),
            it.next().expect("3 parts"),
            it.next().expect("3 parts"),
        )
    };
    let ((r1, n1, c1), (r2, n2, c2)) = (split(q1), split(q2));
    let term = |rand: Tensor<2>, data: Tensor<2>, next: Tensor<2>, curr: Tensor<2>| {
        let cat = Tensor::cat(vec![rand, data.clone(), next, curr], 1);
        let lse = logsumexp(cat.div_scalar(s.temperature)).mul_scalar(s.temperature);
        (lse.mean() - data.mean()).mul_scalar(s.min_q_weight)
    };
    let (d1, d2) = q_data;
    (term(r1, d1, n1, c1), term(r2, d2, n2, c2))
}

/// TD loss plus both CQL penalties.
#[allow(clippy::too_many_arguments)]
pub fn critic_loss(
    critic: &Critic,
    target: &Critic,
    actor: &Actor,
    batch: &FeatureBatch,
    sigma: f64,
    clip: f64,
    s: &CqlSettings,
    noise_next: Tensor<2>,
    noise: CqlNoise,
) -> CriticLoss {
    let td = td_loss(critic, target, actor, batch, sigma, clip, noise_next);
    let (p1, p2) = cql_penalty(
        critic,
        actor,
        batch,
        (td.q1.clone(), td.q2.clone()),
        sigma,
        clip,
        s,
        noise,
    );
    CriticLoss {
        loss: td.loss + p1 + p2,
        q1: td.q1,
        q2: td.q2,
    }
}

pub fn actor_loss(
    actor: &Actor,
    critic: &Critic,
    features: Tensor<2>,
    sigma: f64,
    clip: f64,
    noise: Tensor<2>,
) -> Tensor<1> {
    let features = features.detach();
    let sampled = sample_action(actor.mean(features.clone()), sigma, clip, noise);
    let (q1, q2) = critic.forward(features, sampled);
    -q1.min_pair(q2).mean()
}
