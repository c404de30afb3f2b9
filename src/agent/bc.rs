//! BC — the actor alone, on MSE(â, a_data) with â a truncated-normal sample (V-D4RL's BC agent).

use crate::model::heads::{mse, sample_action, Actor};
use burn::tensor::Tensor;

pub fn actor_loss(
    actor: &Actor,
    features: Tensor<2>,
    action: Tensor<2>,
    sigma: f64,
    clip: f64,
    noise: Tensor<2>,
) -> Tensor<1> {
    mse(
        sample_action(actor.mean(features), sigma, clip, noise),
        action,
    )
}
