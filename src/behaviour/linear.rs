//! A linear policy on normalised state, a = clip(M·(s − μ)/σ (+ exploration noise), ±1): what
//! ARS trains, and what `vbpr collect --policy ARS_RUN` rolls out.

use crate::env::policy::{Policy, PolicyInput};
use anyhow::{bail, Result};
use rand::SeedableRng;
use serde::{Deserialize, Serialize};
use std::path::Path;

/// Running mean and variance of states (Welford), for ARS's V2 normalisation.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct StateNormalizer {
    pub count: f64,
    pub mean: Vec<f64>,
    pub m2: Vec<f64>,
}

impl StateNormalizer {
    pub fn new(dim: usize) -> Self {
        StateNormalizer {
            count: 0.0,
            mean: vec![0.0; dim],
            m2: vec![0.0; dim],
        }
    }
    pub fn push(&mut self, s: &[f32]) {
        self.count += 1.0;
        for (i, &x) in s.iter().enumerate() {
            let d = x as f64 - self.mean[i];
            self.mean[i] += d / self.count;
            self.m2[i] += d * (x as f64 - self.mean[i]);
        }
    }
    /// Merge another normaliser's statistics (Chan et al.'s parallel update).
    pub fn merge(&mut self, other: &StateNormalizer) {
        if other.count == 0.0 {
            return;
        }
        let n = self.count + other.count;
        for i in 0..self.mean.len() {
            let d = other.mean[i] - self.mean[i];
            self.m2[i] += other.m2[i] + d * d * self.count * other.count / n;
            self.mean[i] += d * other.count / n;
        }
        self.count = n;
    }
    /// Standard deviations, with 1 where there is no spread yet (ARS's convention).
    pub fn std(&self) -> Vec<f64> {
        self.m2
            .iter()
            .map(|m2| {
                let v = if self.count > 1.0 {
                    m2 / self.count
                } else {
                    0.0
                };
                if v < 1e-8 {
                    1.0
                } else {
                    v.sqrt()
                }
            })
            .collect()
    }
}

/// The saved form of a linear policy (`ars_policy.json`, `checkpoints/iter-NNNN.json`).
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct LinearPolicyFile {
    pub task: String,
    pub iteration: u64,
    /// Return of the policy's evaluation episodes at this iteration.
    pub eval_return: f64,
    pub action_dim: usize,
    pub state_dim: usize,
    /// Row-major (action_dim × state_dim).
    pub weights: Vec<f32>,
    pub state_mean: Vec<f64>,
    pub state_std: Vec<f64>,
}

pub struct LinearPolicy {
    pub file: LinearPolicyFile,
    /// Gaussian exploration noise added to the action (`--noise`).
    pub noise: f64,
    rng: rand_chacha::ChaCha8Rng,
}

impl LinearPolicy {
    pub fn new(file: LinearPolicyFile, noise: f64) -> Self {
        LinearPolicy {
            file,
            noise,
            rng: rand_chacha::ChaCha8Rng::seed_from_u64(0),
        }
    }

    /// A parsed policy file, checked for consistent shapes (`path` names it in errors).
    pub fn checked(file: LinearPolicyFile, path: &Path, noise: f64) -> Result<Self> {
        if file.weights.len() != file.action_dim * file.state_dim {
            bail!(
                "{}: weights have {} values, expected {}×{}",
                path.display(),
                file.weights.len(),
                file.action_dim,
                file.state_dim
            );
        }
        Ok(Self::new(file, noise))
    }

    /// The deterministic action for a state, with weights `w` (the policy's own, or a perturbed
    /// copy during ARS).
    pub fn act_with(
        w: &[f32],
        mean: &[f64],
        std: &[f64],
        state: &[f32],
        action_dim: usize,
    ) -> Vec<f32> {
        let s: Vec<f64> = state
            .iter()
            .zip(mean)
            .zip(std)
            .map(|((&x, m), sd)| (x as f64 - m) / sd)
            .collect();
        (0..action_dim)
            .map(|a| {
                let row = &w[a * s.len()..][..s.len()];
                (row.iter().zip(&s).map(|(&w, &x)| w as f64 * x).sum::<f64>()).clamp(-1.0, 1.0)
                    as f32
            })
            .collect()
    }
}

impl Policy for LinearPolicy {
    fn begin_episode(&mut self, seed: u64, episode: u64) {
        self.rng = crate::rng::rng_for(seed, crate::rng::stream::POLICY, episode);
    }
    fn act(&mut self, input: &PolicyInput) -> Result<Vec<f32>> {
        let f = &self.file;
        if input.state.len() != f.state_dim {
            bail!(
                "linear policy for {} expects {} state values, got {}",
                f.task,
                f.state_dim,
                input.state.len()
            );
        }
        let mut a = Self::act_with(
            &f.weights,
            &f.state_mean,
            &f.state_std,
            input.state,
            f.action_dim,
        );
        super::add_action_noise(&mut a, self.noise, &mut self.rng);
        Ok(a)
    }
}
