//! Behaviour policies trained on proprioceptive state (no rendering), to generate V-D4RL-style
//! datasets: Augmented Random Search (the default; practical on 2 CPU cores) and SAC (V-D4RL's
//! own choice; for a GPU or long runs). Both write the same run layout: `returns.jsonl` (one
//! line per iteration, evaluated ones naming a checkpoint), `checkpoints/<name>.json` policy
//! files and the final policy file, which `vbpr collect` turns into datasets.

pub mod ars;
pub mod d4rl;
pub mod levels;
pub mod linear;
pub mod mlp;
pub mod sac;

pub use linear::LinearPolicy;
pub use mlp::MlpPolicy;

use crate::env::rollout::run_jobs;
use crate::env::{Distraction, EnvSpec};
use anyhow::Result;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// One line of `returns.jsonl`.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct ReturnsLine {
    pub iteration: u64,
    pub eval_return: Option<f64>,
    pub train_return_mean: f64,
    pub train_return_max: f64,
    pub agent_steps: u64,
    pub wall_s: f64,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub checkpoint: Option<String>,
}

/// A dm_control task without rendering (behaviour training runs on proprioceptive state),
/// with an environment seed from `crate::rng::env_seed`.
pub(crate) fn state_only(task: &str, seed: u64) -> EnvSpec {
    EnvSpec {
        render: false,
        ..EnvSpec::vd4rl(task, seed, Distraction::none(), None)
    }
}

/// Returns of state-only episodes of the deterministic policy `act`, one per environment seed.
pub(crate) fn evaluate(
    task: &str,
    seeds: &[u64],
    workers: usize,
    steps: usize,
    act: impl Fn(&[f32]) -> Vec<f32> + Sync,
) -> Result<Vec<f64>> {
    Ok(evaluate_episodes(task, seeds, workers, steps, act)?
        .into_iter()
        .map(|(r, _)| r)
        .collect())
}

/// Return and length (steps played) of state-only episodes of the deterministic policy `act`,
/// one per environment seed: a return of −4 over 12 steps reads as "falls at once".
pub(crate) fn evaluate_episodes(
    task: &str,
    seeds: &[u64],
    workers: usize,
    steps: usize,
    act: impl Fn(&[f32]) -> Vec<f32> + Sync,
) -> Result<Vec<(f64, u64)>> {
    let mut episodes = vec![(0.0, 0); seeds.len()];
    run_jobs(
        seeds,
        workers,
        |&seed| state_only(task, seed),
        |&seed| format!("{task} evaluation episode (env seed {seed})"),
        || (),
        |_, server, _| {
            // Between episodes, a stop asked for by a signal ends the evaluation (an episode
            // in progress finishes first: env servers ignore the cluster's SIGTERM).
            if let Some(signal) = crate::interrupt::requested() {
                return Err(crate::interrupt::Interrupted {
                    signal,
                    out: std::path::PathBuf::from(task),
                    at: "during an evaluation".into(),
                }
                .into());
            }
            let mut obs = server.reset()?;
            let (mut ret, mut len) = (0.0, 0u64);
            for _ in 0..steps {
                let step = server.step(&act(&obs.state))?;
                ret += step.reward;
                len += 1;
                obs = step.obs;
                if step.last {
                    break;
                }
            }
            Ok((ret, len))
        },
        |i, r| {
            episodes[i] = r;
            Ok(())
        },
    )?;
    Ok(episodes)
}

/// Gaussian exploration noise on an action (`vbpr collect --noise`), kept inside [−1, 1].
pub fn add_action_noise(action: &mut [f32], noise: f64, rng: &mut impl rand::Rng) {
    use rand_distr::{Distribution, StandardNormal};
    if noise > 0.0 {
        for x in action.iter_mut() {
            let e: f64 = StandardNormal.sample(rng);
            *x = (*x as f64 + noise * e).clamp(-1.0, 1.0) as f32;
        }
    }
}

/// Load a behaviour policy file, linear (ARS) or MLP (SAC), with its action dimension.
pub fn load_state_policy(
    path: &Path,
    noise: f64,
) -> Result<(Box<dyn crate::env::policy::Policy>, usize)> {
    // Parsed once: SAC's files are megabytes of JSON.
    let value: serde_json::Value = crate::config::load_json(path)?;
    let invalid =
        |e: serde_json::Error| anyhow::anyhow!("{}: invalid policy file ({e})", path.display());
    Ok(if value.get("layers").is_some() {
        let p = MlpPolicy::checked(serde_json::from_value(value).map_err(invalid)?, path, noise)?;
        let dim = p.file.action_dim;
        (Box::new(p), dim)
    } else {
        let p =
            LinearPolicy::checked(serde_json::from_value(value).map_err(invalid)?, path, noise)?;
        let dim = p.file.action_dim;
        (Box::new(p), dim)
    })
}

/// The final policy file of a behaviour run (ARS's or SAC's), if `dir` is one.
pub fn final_policy_file(dir: &Path) -> Option<PathBuf> {
    [ars::POLICY_FILE, sac::POLICY_FILE]
        .into_iter()
        .map(|f| dir.join(f))
        .find(|p| p.is_file())
}

/// The policy file of checkpoint `name` of a behaviour run.
pub fn checkpoint_file(run: &Path, name: &str) -> PathBuf {
    run.join("checkpoints").join(format!("{name}.json"))
}
