//! Augmented Random Search (Mania et al. 2018, V2-t): a linear policy on normalised state,
//! improved along the best of N random directions from paired ± rollouts. It needs only episode
//! returns, and state-only dm_control runs far faster than rendering, so it trains behaviour
//! policies on 2 CPU cores (`vbpr behaviour train`).
//!
//! Each iteration draws N directions δ_k; rolls out w ± ν·δ_k (the same environment seed for
//! both signs); keeps the b directions with the largest max(r+, r−); and steps
//! w ← w + α / (b·σ_R) · Σ (r+ − r−)·δ_k, with σ_R the std of those 2b returns. State statistics
//! from all rollouts update the normaliser after each iteration. Everything an iteration draws
//! comes from the generator `(seed, ARS, iteration)`, so a resumed run equals an uninterrupted one.

use super::linear::{LinearPolicy, LinearPolicyFile, StateNormalizer};
use super::{evaluate, state_only, ReturnsLine};
use crate::env::rollout::{run_jobs, FULL_EPISODE_STEPS};
use crate::env::EnvServer;
use crate::metrics::JsonlWriter;
use crate::train::checkpoint;
use anyhow::{bail, Context, Result};
use rand_distr::{Distribution, StandardNormal};
use serde::{Deserialize, Serialize};
use std::path::PathBuf;
use std::time::Instant;

const ARS_STREAM: u64 = 11;

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ArsConfig {
    pub iterations: u64,
    /// N: random directions per iteration.
    pub directions: usize,
    /// b: best directions used in the update.
    pub top: usize,
    /// α.
    pub step_size: f64,
    /// ν: exploration noise of the perturbations.
    pub noise: f64,
    /// Agent steps per rollout (500 = a full DMC episode at action repeat 2).
    pub episode_steps: usize,
    pub eval_every: u64,
    pub eval_episodes: usize,
    pub seed: u64,
    pub workers: usize,
}

impl Default for ArsConfig {
    fn default() -> Self {
        ArsConfig {
            iterations: 100,
            directions: 16,
            top: 8,
            step_size: 0.02,
            noise: 0.03,
            episode_steps: FULL_EPISODE_STEPS,
            eval_every: 5,
            eval_episodes: 2,
            seed: 0,
            workers: 2,
        }
    }
}

#[derive(Clone, Debug)]
pub struct ArsArgs {
    pub task: String,
    pub config: ArsConfig,
    pub out: PathBuf,
    pub resume: bool,
    pub quiet: bool,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
struct ArsState {
    iteration: u64,
    weights: Vec<f32>,
    normalizer: StateNormalizer,
    agent_steps: u64,
    wall_s: f64,
}

pub const POLICY_FILE: &str = "ars_policy.json";

/// One state-only episode with weights `w`: (return, state statistics, steps).
fn rollout(
    server: &mut EnvServer,
    w: &[f32],
    mean: &[f64],
    std: &[f64],
    steps: usize,
) -> Result<(f64, StateNormalizer, u64)> {
    let a = server.info.action_dim;
    let mut obs = server.reset()?;
    let mut stats = StateNormalizer::new(obs.state.len());
    let (mut ret, mut n) = (0.0, 0u64);
    while (n as usize) < steps {
        stats.push(&obs.state);
        let action = LinearPolicy::act_with(w, mean, std, &obs.state, a);
        let step = server.step(&action)?;
        ret += step.reward;
        n += 1;
        obs = step.obs;
        if step.last {
            break;
        }
    }
    Ok((ret, stats, n))
}

fn policy_file(
    task: &str,
    state: &ArsState,
    a: usize,
    s: usize,
    eval_return: f64,
) -> LinearPolicyFile {
    LinearPolicyFile {
        task: task.to_string(),
        iteration: state.iteration,
        eval_return,
        action_dim: a,
        state_dim: s,
        weights: state.weights.clone(),
        state_mean: state.normalizer.mean.clone(),
        state_std: state.normalizer.std(),
    }
}

pub fn train(args: &ArsArgs) -> Result<Vec<ReturnsLine>> {
    let cfg = &args.config;
    if cfg.directions == 0 || cfg.top == 0 || cfg.top > cfg.directions || cfg.eval_every == 0 {
        bail!("ARS needs 1 <= top <= directions and eval_every >= 1");
    }
    let out = &args.out;
    let resume_from = checkpoint::prepare_run_dir(out, args.resume, "returns.jsonl")?;
    std::fs::create_dir_all(out.join("checkpoints"))
        .with_context(|| format!("{}: cannot create", out.display()))?;
    let probe = EnvServer::spawn(&state_only(&args.task, cfg.seed))?;
    let (a, s) = (probe.info.action_dim, probe.info.state_dim);
    probe.close()?;
    let dim = a * s;
    let mut state = match &resume_from {
        Some(dir) => crate::config::load_json::<ArsState>(&dir.join(checkpoint::STATE_FILE))?,
        None => ArsState {
            iteration: 0,
            weights: vec![0.0; dim],
            normalizer: StateNormalizer::new(s),
            agent_steps: 0,
            wall_s: 0.0,
        },
    };
    crate::config::write_json(
        &out.join("config.json"),
        &serde_json::json!({ "task": args.task, "algo": "ars", "ars": cfg, "vbpr_version": crate::version() }),
    )?;
    let mut log = JsonlWriter::open(
        &out.join("returns.jsonl"),
        Some(("iteration", state.iteration)),
    )?;
    let bar = (!args.quiet).then(|| crate::progress::bar(cfg.iterations, "iterations"));
    if let Some(b) = &bar {
        b.set_position(state.iteration);
    }
    let t0 = Instant::now();
    let wall0 = state.wall_s;
    let mut lines = Vec::new();
    while state.iteration < cfg.iterations {
        let it = state.iteration;
        let mut rng = crate::rng::rng_for(cfg.seed, ARS_STREAM, it);
        let deltas: Vec<Vec<f32>> = (0..cfg.directions)
            .map(|_| (0..dim).map(|_| StandardNormal.sample(&mut rng)).collect())
            .collect();
        let (mean, std) = (state.normalizer.mean.clone(), state.normalizer.std());
        let jobs: Vec<(usize, f32)> = (0..cfg.directions)
            .flat_map(|k| [(k, 1.0f32), (k, -1.0)])
            .collect();
        let mut results: Vec<Option<(f64, StateNormalizer, u64)>> = vec![None; jobs.len()];
        let seed_of = |k: usize| cfg.seed * 1_000_000_000 + it * 1000 + k as u64;
        run_jobs(
            &jobs,
            cfg.workers,
            |&(k, _)| state_only(&args.task, seed_of(k)),
            || (),
            |_, server, &(k, sign)| {
                let w: Vec<f32> = state
                    .weights
                    .iter()
                    .zip(&deltas[k])
                    .map(|(w, d)| w + sign * cfg.noise as f32 * d)
                    .collect();
                rollout(server, &w, &mean, &std, cfg.episode_steps)
            },
            |i, r| {
                results[i] = Some(r);
                Ok(())
            },
        )?;
        let results: Vec<(f64, StateNormalizer, u64)> = results
            .into_iter()
            .map(|r| r.expect("every job finished"))
            .collect();
        let returns: Vec<f64> = results.iter().map(|r| r.0).collect();
        let mut order: Vec<usize> = (0..cfg.directions).collect();
        order.sort_by(|&x, &y| {
            let (mx, my) = (
                returns[2 * x].max(returns[2 * x + 1]),
                returns[2 * y].max(returns[2 * y + 1]),
            );
            my.partial_cmp(&mx).unwrap_or(std::cmp::Ordering::Equal)
        });
        let top = &order[..cfg.top];
        let used: Vec<f64> = top
            .iter()
            .flat_map(|&k| [returns[2 * k], returns[2 * k + 1]])
            .collect();
        let (_, sigma_r) = crate::env::eval::mean_std(&used);
        if sigma_r > 1e-12 {
            let scale = cfg.step_size / (cfg.top as f64 * sigma_r);
            for &k in top {
                let diff = (returns[2 * k] - returns[2 * k + 1]) * scale;
                for (w, d) in state.weights.iter_mut().zip(&deltas[k]) {
                    *w += (diff * *d as f64) as f32;
                }
            }
        }
        for r in &results {
            state.normalizer.merge(&r.1);
            state.agent_steps += r.2;
        }
        state.iteration += 1;
        let eval_now = state.iteration % cfg.eval_every == 0 || state.iteration == cfg.iterations;
        let mut line = ReturnsLine {
            iteration: state.iteration,
            eval_return: None,
            train_return_mean: returns.iter().sum::<f64>() / returns.len() as f64,
            train_return_max: returns.iter().cloned().fold(f64::MIN, f64::max),
            agent_steps: state.agent_steps,
            wall_s: wall0 + t0.elapsed().as_secs_f64(),
            checkpoint: None,
        };
        if eval_now {
            let (mean, std) = (state.normalizer.mean.clone(), state.normalizer.std());
            let seeds: Vec<u64> = (0..cfg.eval_episodes.max(1) as u64)
                .map(|e| 2_000_000_000 + cfg.seed * 100_000 + state.iteration * 100 + e)
                .collect();
            let eval_returns = evaluate(&args.task, &seeds, cfg.workers, cfg.episode_steps, |s| {
                LinearPolicy::act_with(&state.weights, &mean, &std, s, a)
            })?;
            let eval_return = eval_returns.iter().sum::<f64>() / eval_returns.len() as f64;
            line.eval_return = Some(eval_return);
            let name = format!("iter-{:04}", state.iteration);
            let file = policy_file(&args.task, &state, a, s, eval_return);
            crate::config::write_json(&super::checkpoint_file(out, &name), &file)?;
            crate::config::write_json(&out.join(POLICY_FILE), &file)?;
            line.checkpoint = Some(name);
            state.wall_s = line.wall_s;
            checkpoint::save(out, |tmp| {
                crate::config::write_json(&tmp.join(checkpoint::STATE_FILE), &state)
            })?;
        }
        log.write(&line)?;
        if let Some(b) = &bar {
            b.set_position(state.iteration);
            b.set_message(format!(
                "ARS {} train {:.1}{}",
                args.task,
                line.train_return_mean,
                line.eval_return
                    .map_or(String::new(), |e| format!(" eval {e:.1}"))
            ));
        }
        lines.push(line);
    }
    if let Some(b) = bar {
        b.finish();
    }
    Ok(lines)
}
