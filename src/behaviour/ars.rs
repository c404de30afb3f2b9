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
use crate::env::rollout::run_jobs;
use crate::env::EnvServer;
use crate::metrics::JsonlWriter;
use crate::rng::{env_seed, rng_for, stream, EnvPurpose};
use crate::run_folder::RunFolder;
use anyhow::{bail, Context, Result};
use rand_distr::{Distribution, StandardNormal};
use serde::{Deserialize, Serialize};
use std::path::PathBuf;

/// ARS settings (defaults: `configs/ars.json`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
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
    /// `configs/ars.json`.
    fn default() -> Self {
        crate::config::defaults("ars")
    }
}

impl ArsConfig {
    pub fn load(file: Option<&std::path::Path>) -> Result<Self> {
        crate::config::load("ars", file)
    }
}

#[derive(Clone, Debug)]
pub struct ArsArgs {
    pub task: String,
    pub config: ArsConfig,
    pub out: PathBuf,
    pub resume: bool,
    /// With `resume`: continue even if the configuration differs from the checkpoint's.
    pub force: bool,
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

crate::counters_with_wall_time!(ArsState, iteration);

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

/// Train a linear policy with ARS: set up, iterate, evaluate every `eval_every` iterations.
pub fn train(args: &ArsArgs) -> Result<Vec<ReturnsLine>> {
    let mut ws = Workspace::new(args)?;
    let mut lines = Vec::new();
    while ws.folder.state.iteration < ws.cfg.iterations {
        lines.push(ws.iteration()?);
        // Everything an iteration carries on with is in the state (each iteration draws from
        // its own generator), so a checkpoint between two resumes exactly.
        ws.folder.boundary(|_| Ok(()))?;
    }
    if let Some(b) = &ws.folder.bar {
        b.finish();
    }
    Ok(lines)
}

/// A running ARS training.
struct Workspace<'a> {
    args: &'a ArsArgs,
    cfg: &'a ArsConfig,
    /// The lock, the counters (the policy itself: ARS's whole state), checkpoints, the bar.
    folder: RunFolder<ArsState>,
    action_dim: usize,
    state_dim: usize,
    log: JsonlWriter,
}

impl<'a> Workspace<'a> {
    fn new(args: &'a ArsArgs) -> Result<Self> {
        let cfg = &args.config;
        if cfg.directions == 0 || cfg.top == 0 || cfg.top > cfg.directions || cfg.eval_every == 0 {
            bail!("ARS needs 1 <= top <= directions and eval_every >= 1");
        }
        let out = &args.out;
        let mut folder = RunFolder::open(out, args.resume, "returns.jsonl", "iteration", || {
            ArsState {
                iteration: 0,
                weights: Vec::new(),
                normalizer: StateNormalizer::new(0),
                agent_steps: 0,
                wall_s: 0.0,
            }
        })?;
        std::fs::create_dir_all(out.join("checkpoints"))
            .with_context(|| format!("{}: cannot create", out.display()))?;
        let probe = EnvServer::spawn(&state_only(
            &args.task,
            env_seed(EnvPurpose::ArsRollout, cfg.seed, 0, 0)?,
        ))?;
        let (a, s) = (probe.info.action_dim, probe.info.state_dim);
        probe.close()?;
        if folder.resume_from.is_none() {
            // A fresh run: the zero policy, in the env's shape.
            folder.state.weights = vec![0.0; a * s];
            folder.state.normalizer = StateNormalizer::new(s);
        }
        folder.config(
            &serde_json::json!({ "task": args.task, "algo": "ars", "ars": cfg, "vbpr_version": crate::version() }),
            args.force,
        )?;
        let log = JsonlWriter::open(
            &out.join("returns.jsonl"),
            Some(("iteration", folder.state.iteration)),
        )?;
        folder.show_progress(args.quiet, cfg.iterations, "iterations");
        folder.start_clock();
        Ok(Workspace {
            args,
            cfg,
            folder,
            action_dim: a,
            state_dim: s,
            log,
        })
    }

    /// One ARS iteration: 2N rollouts, the update, and — when due — evaluation and checkpoint.
    fn iteration(&mut self) -> Result<ReturnsLine> {
        let (cfg, it) = (self.cfg, self.folder.state.iteration);
        let dim = self.weights_len();
        let mut rng = rng_for(cfg.seed, stream::ARS, it);
        let deltas: Vec<Vec<f32>> = (0..cfg.directions)
            .map(|_| (0..dim).map(|_| StandardNormal.sample(&mut rng)).collect())
            .collect();
        let (mean, std) = (
            self.folder.state.normalizer.mean.clone(),
            self.folder.state.normalizer.std(),
        );
        let jobs: Vec<(usize, f32)> = (0..cfg.directions)
            .flat_map(|k| [(k, 1.0f32), (k, -1.0)])
            .collect();
        // Both signs of a direction play the same environment.
        let seeds: Vec<u64> = (0..cfg.directions)
            .map(|k| env_seed(EnvPurpose::ArsRollout, cfg.seed, it, k as u64))
            .collect::<Result<_>>()?;
        let mut results: Vec<Option<(f64, StateNormalizer, u64)>> = vec![None; jobs.len()];
        let weights = &self.folder.state.weights;
        run_jobs(
            &jobs,
            cfg.workers,
            |&(k, _)| state_only(&self.args.task, seeds[k]),
            |&(k, sign)| format!("{} ARS rollout, direction {k} ({sign:+})", self.args.task),
            || (),
            |_, server, &(k, sign)| {
                let w: Vec<f32> = weights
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
        self.step_weights(&returns, &deltas);
        for r in &results {
            self.folder.state.normalizer.merge(&r.1);
            self.folder.state.agent_steps += r.2;
        }
        self.folder.state.iteration += 1;
        let mut line = ReturnsLine {
            iteration: self.folder.state.iteration,
            eval_return: None,
            train_return_mean: returns.iter().sum::<f64>() / returns.len() as f64,
            train_return_max: returns.iter().cloned().fold(f64::MIN, f64::max),
            agent_steps: self.folder.state.agent_steps,
            wall_s: self.folder.wall_s(),
            checkpoint: None,
        };
        if crate::schedule::due(self.folder.state.iteration, cfg.eval_every, cfg.iterations) {
            self.evaluate(&mut line)?;
        }
        self.log.write(&line)?;
        if let Some(b) = &self.folder.bar {
            b.set_position(self.folder.state.iteration);
            b.set_message(format!(
                "ARS {} train {:.1}{}",
                self.args.task,
                line.train_return_mean,
                line.eval_return
                    .map_or(String::new(), |e| format!(" eval {e:.1}"))
            ));
        }
        Ok(line)
    }

    fn weights_len(&self) -> usize {
        self.action_dim * self.state_dim
    }

    /// w ← w + α / (b·σ_R) · Σ_top (r+ − r−)·δ_k over the b best directions.
    fn step_weights(&mut self, returns: &[f64], deltas: &[Vec<f32>]) {
        let cfg = self.cfg;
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
        let (_, sigma_r) = crate::stats::mean_std(&used);
        if sigma_r > 1e-12 {
            let scale = cfg.step_size / (cfg.top as f64 * sigma_r);
            for &k in top {
                let diff = (returns[2 * k] - returns[2 * k + 1]) * scale;
                for (w, d) in self.folder.state.weights.iter_mut().zip(&deltas[k]) {
                    *w += (diff * *d as f64) as f32;
                }
            }
        }
    }

    /// Evaluate the current policy, save it as a checkpoint policy file and checkpoint the run.
    fn evaluate(&mut self, line: &mut ReturnsLine) -> Result<()> {
        let (cfg, out) = (self.cfg, &self.args.out);
        let (a, s) = (self.action_dim, self.state_dim);
        let (mean, std) = (
            self.folder.state.normalizer.mean.clone(),
            self.folder.state.normalizer.std(),
        );
        let seeds: Vec<u64> = (0..cfg.eval_episodes.max(1) as u64)
            .map(|e| {
                env_seed(
                    EnvPurpose::ArsEval,
                    cfg.seed,
                    self.folder.state.iteration,
                    e,
                )
            })
            .collect::<Result<_>>()?;
        let weights = &self.folder.state.weights;
        let eval_returns = evaluate(
            &self.args.task,
            &seeds,
            cfg.workers,
            cfg.episode_steps,
            |x| LinearPolicy::act_with(weights, &mean, &std, x, a),
        )?;
        let eval_return = eval_returns.iter().sum::<f64>() / eval_returns.len() as f64;
        line.eval_return = Some(eval_return);
        let name = format!("iter-{:04}", self.folder.state.iteration);
        let file = policy_file(&self.args.task, &self.folder.state, a, s, eval_return);
        crate::config::write_json(&super::checkpoint_file(out, &name), &file)?;
        crate::config::write_json(&out.join(POLICY_FILE), &file)?;
        line.checkpoint = Some(name);
        self.folder.state.wall_s = line.wall_s;
        self.snapshot()
    }

    fn snapshot(&self) -> Result<()> {
        self.folder.checkpoint(|_| Ok(()))
    }
}
