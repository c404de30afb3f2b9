//! An MLP state policy as SAC saves it (`sac_policy.json`, `checkpoints/step-NNNNNNN.json`):
//! plain numbers, evaluated in pure Rust so that rollout workers need no tensor backend. The
//! action is tanh of the first `action_dim` outputs (the squashed Gaussian's mean), as SAC
//! evaluates.

use crate::env::policy::{Policy, PolicyInput};
use anyhow::{bail, Result};
use rand::SeedableRng;
use serde::{Deserialize, Serialize};
use std::path::Path;

/// A burn `Linear` layer's numbers.
pub fn dense_layer(l: &burn::nn::Linear) -> DenseLayer {
    use crate::data::tensors::to_vec;
    let [d_in, d_out] = l.weight.val().dims();
    let bias = match &l.bias {
        Some(b) => to_vec(b.val().unsqueeze::<2>()),
        None => vec![0.0; d_out],
    };
    DenseLayer {
        d_in,
        d_out,
        weight: to_vec(l.weight.val()),
        bias,
    }
}

/// One affine layer: `y = x·W + b`, `W` row-major (d_in × d_out), as burn stores it.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct DenseLayer {
    pub d_in: usize,
    pub d_out: usize,
    pub weight: Vec<f32>,
    pub bias: Vec<f32>,
}

impl DenseLayer {
    /// `self` then `next` with nothing between them, as one affine layer: x·(W₁W₂) + (b₁W₂ + b₂)
    /// (a linear encoder output feeding the actor's first layer, in a file that puts a ReLU
    /// between every two layers).
    pub fn then(&self, next: &DenseLayer) -> DenseLayer {
        assert_eq!(self.d_out, next.d_in, "composed layers must chain");
        let (n, m, k) = (self.d_in, self.d_out, next.d_out);
        let mut weight = vec![0f32; n * k];
        for i in 0..n {
            for j in 0..m {
                let w = self.weight[i * m + j];
                let row = &next.weight[j * k..][..k];
                for (o, &x) in weight[i * k..][..k].iter_mut().zip(row) {
                    *o += w * x;
                }
            }
        }
        let mut bias = next.bias.clone();
        for (j, &b) in self.bias.iter().enumerate() {
            for (o, &x) in bias.iter_mut().zip(&next.weight[j * k..][..k]) {
                *o += b * x;
            }
        }
        DenseLayer {
            d_in: n,
            d_out: k,
            weight,
            bias,
        }
    }
}

#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct MlpPolicyFile {
    pub task: String,
    /// Agent steps of training when this policy was saved.
    pub step: u64,
    pub eval_return: f64,
    pub action_dim: usize,
    pub state_dim: usize,
    /// ReLU between layers, none after the last.
    pub layers: Vec<DenseLayer>,
}

impl MlpPolicyFile {
    /// The deterministic action tanh(μ(s)).
    pub fn act(&self, state: &[f32]) -> Vec<f32> {
        let mut x: Vec<f32> = state.to_vec();
        let last = self.layers.len() - 1;
        for (i, l) in self.layers.iter().enumerate() {
            let mut y = l.bias.clone();
            for (r, &xi) in x.iter().enumerate() {
                let row = &l.weight[r * l.d_out..][..l.d_out];
                for (yj, &w) in y.iter_mut().zip(row) {
                    *yj += xi * w;
                }
            }
            if i < last {
                y.iter_mut().for_each(|v| *v = v.max(0.0));
            }
            x = y;
        }
        x[..self.action_dim].iter().map(|v| v.tanh()).collect()
    }

    fn check(&self, path: &Path) -> Result<()> {
        let Some(first) = self.layers.first() else {
            bail!("{}: policy has no layers", path.display())
        };
        if first.d_in != self.state_dim {
            bail!(
                "{}: first layer takes {} inputs, state has {}",
                path.display(),
                first.d_in,
                self.state_dim
            );
        }
        for (i, l) in self.layers.iter().enumerate() {
            if l.weight.len() != l.d_in * l.d_out || l.bias.len() != l.d_out {
                bail!(
                    "{}: layer {i} has {} weights and {} biases for {}×{}",
                    path.display(),
                    l.weight.len(),
                    l.bias.len(),
                    l.d_in,
                    l.d_out
                );
            }
            if i > 0 && self.layers[i - 1].d_out != l.d_in {
                bail!("{}: layer {i} does not fit the one before", path.display());
            }
        }
        if self.layers.last().unwrap().d_out < self.action_dim {
            bail!(
                "{}: last layer has fewer outputs than the {} actions",
                path.display(),
                self.action_dim
            );
        }
        Ok(())
    }
}

pub struct MlpPolicy {
    pub file: MlpPolicyFile,
    /// Gaussian exploration noise added to the action (`--noise`).
    pub noise: f64,
    rng: rand_chacha::ChaCha8Rng,
}

impl MlpPolicy {
    /// A parsed policy file, checked for consistent shapes (`path` names it in errors).
    pub fn checked(file: MlpPolicyFile, path: &Path, noise: f64) -> Result<Self> {
        file.check(path)?;
        Ok(MlpPolicy {
            file,
            noise,
            rng: rand_chacha::ChaCha8Rng::seed_from_u64(0),
        })
    }
}

impl Policy for MlpPolicy {
    fn begin_episode(&mut self, seed: u64, episode: u64) {
        self.rng = crate::rng::rng_for(seed, crate::rng::stream::POLICY, episode);
    }
    fn act(&mut self, input: &PolicyInput) -> Result<Vec<f32>> {
        if input.state.len() != self.file.state_dim {
            bail!(
                "MLP policy for {} expects {} state values, got {}",
                self.file.task,
                self.file.state_dim,
                input.state.len()
            );
        }
        let mut a = self.file.act(input.state);
        super::add_action_noise(&mut a, self.noise, &mut self.rng);
        Ok(a)
    }
}

#[cfg(test)]
mod tests {
    use super::DenseLayer;

    fn apply(l: &DenseLayer, x: &[f32]) -> Vec<f32> {
        (0..l.d_out)
            .map(|o| {
                l.bias[o]
                    + (0..l.d_in)
                        .map(|i| x[i] * l.weight[i * l.d_out + o])
                        .sum::<f32>()
            })
            .collect()
    }

    /// Folding a linear layer into the next one changes no output (up to rounding).
    #[test]
    fn a_folded_pair_of_layers_computes_what_the_two_do() {
        let layer = |d_in: usize, d_out: usize, k: f32| DenseLayer {
            d_in,
            d_out,
            weight: (0..d_in * d_out).map(|i| (i as f32 * k).sin()).collect(),
            bias: (0..d_out).map(|i| (i as f32 * k).cos()).collect(),
        };
        let (a, b) = (layer(3, 4, 0.7), layer(4, 2, 1.3));
        let folded = a.then(&b);
        assert_eq!((folded.d_in, folded.d_out), (3, 2));
        for x in [[0.5f32, -1.0, 2.0], [0.0, 0.0, 0.0], [3.0, 0.1, -0.4]] {
            let two = apply(&b, &apply(&a, &x));
            let one = apply(&folded, &x);
            for (p, q) in two.iter().zip(&one) {
                assert!((p - q).abs() < 1e-5, "{two:?} vs {one:?}");
            }
        }
    }
}
