//! Soft Actor-Critic on proprioceptive state (Haarnoja et al. 2018) — V-D4RL's behaviour agent,
//! for a GPU or long CPU runs (`vbpr behaviour train --algo sac`).
//!
//! Actor: MLP (3 × 256, ReLU) → (μ, log σ), log σ clamped to [log σ_min, log σ_max];
//! a = tanh(μ + σ·ε), log π(a) = Σ [log N(ε) − log σ − log(1 − tanh²(u))].
//! Critic: twin MLPs Q(s, a) with a Polyak target (τ = 5e-3);
//! y = r + γ·d·(min Q̄(s', a') − α·log π(a'|s')), loss = MSE(Q1, y) + MSE(Q2, y).
//! Actor loss = mean(α·log π(a|s) − min Q(s, a)); temperature loss = −α·mean(log π + H̄),
//! H̄ = −|A| (automatic entropy tuning). One update per environment step after `seed_steps`
//! uniform-random steps.
//!
//! Defaults are those of the generator V-D4RL's README links (philipjball/SAC_PyTorch,
//! `dmc_branch`): lr 1e-4, α₀ = 1, log σ ∈ [−20, 2], 10,000 random environment steps, PyTorch's
//! default layer initialisation. An earlier version (DrQ-v2's orthogonal initialisation, log σ
//! squashed by tanh into [−5, 2], α₀ = 0.1, lr 3e-4) overestimated without bound on cheetah_run;
//! curves/README.md has both runs and the ablation.
//!
//! Everything random is drawn from `(seed, stream, step)` and each episode's environment seed
//! from its index; checkpoints are taken at episode ends with the replay buffer, so a resumed run
//! equals an uninterrupted one.

use super::mlp::{dense_layer, MlpPolicyFile};
use super::{evaluate, state_only, ReturnsLine};
use crate::data::tensors::{matrix, to_vec};
use crate::device::{select_device, DeviceChoice};
use crate::env::EnvServer;
use crate::metrics::JsonlWriter;
use crate::model::gaussian::{GaussianPolicy, LogDet, TanhGaussianForm, Temperature};
use crate::model::heads::{mse, normal_noise, torch_mlp, Mlp};
use crate::model::params::Target;
use crate::optim::Trained;
use crate::rng::{env_seed, rng_for, stream, EnvPurpose};
use crate::run_folder::RunFolder;
use anyhow::{bail, Context, Result};
use burn::module::{Module, Param};
use burn::optim::GradientsParams;
use burn::tensor::{Device, Tensor, TensorData};
use rand::Rng;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

pub const POLICY_FILE: &str = "sac_policy.json";

/// SAC settings (defaults: `configs/sac.json`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SacConfig {
    /// Agent steps (environment steps at action repeat 2).
    pub steps: u64,
    /// Uniform-random agent steps before learning starts.
    pub seed_steps: u64,
    pub batch_size: usize,
    pub lr: f64,
    /// Adam's ε (PyTorch's default 1e-8).
    pub adam_eps: f64,
    pub hidden_dim: usize,
    pub hidden_layers: usize,
    pub gamma: f64,
    pub tau: f64,
    pub init_temperature: f64,
    pub log_std_min: f64,
    pub log_std_max: f64,
    /// Agent steps per episode (500 = a full DMC episode at action repeat 2).
    pub episode_steps: usize,
    /// Evaluate, save a policy checkpoint and checkpoint the run at the first episode end after
    /// every `eval_every` steps.
    pub eval_every: u64,
    pub eval_episodes: usize,
    pub seed: u64,
    /// Parallel evaluation episodes.
    pub workers: usize,
}

impl Default for SacConfig {
    /// `configs/sac.json`.
    fn default() -> Self {
        crate::config::defaults("sac")
    }
}

impl SacConfig {
    pub fn load(file: Option<&Path>) -> Result<Self> {
        crate::config::load("sac", file)
    }
}

#[derive(Clone, Debug)]
pub struct SacArgs {
    pub task: String,
    pub config: SacConfig,
    pub device: DeviceChoice,
    pub out: PathBuf,
    pub resume: bool,
    /// With `resume`: continue even if the configuration differs from the checkpoint's.
    pub force: bool,
    pub quiet: bool,
}

#[derive(Module, Debug)]
pub struct SacCritic {
    pub q1: Mlp,
    pub q2: Mlp,
}

impl From<&SacConfig> for TanhGaussianForm {
    fn from(cfg: &SacConfig) -> Self {
        TanhGaussianForm {
            min: cfg.log_std_min,
            max: cfg.log_std_max,
            log_det: LogDet::Exact,
        }
    }
}

/// `hidden_layers` ReLU layers of `hidden_dim`, PyTorch's default initialisation.
fn mlp(first: usize, last: usize, cfg: &SacConfig, rng: &mut impl Rng, device: &Device) -> Mlp {
    let mut dims = vec![first];
    dims.extend(std::iter::repeat_n(cfg.hidden_dim, cfg.hidden_layers));
    dims.push(last);
    torch_mlp(&dims, rng, device)
}

pub use crate::model::heads::squashed_log_prob;

impl SacCritic {
    pub fn forward(&self, state: Tensor<2>, action: Tensor<2>) -> (Tensor<2>, Tensor<2>) {
        let x = Tensor::cat(vec![state, action], 1);
        (self.q1.forward(x.clone()), self.q2.forward(x))
    }
}

/// One batch of transitions as tensors: state and next state (B, S), action (B, A), reward and
/// discount (B, 1).
pub struct SacBatch {
    pub state: Tensor<2>,
    pub action: Tensor<2>,
    pub reward: Tensor<2>,
    pub discount: Tensor<2>,
    pub next_state: Tensor<2>,
}

/// Soft TD loss MSE(Q1, y) + MSE(Q2, y), y = r + γ·d·(min Q̄(s', a') − α·log π(a'|s')) with
/// a' = the actor's sample at s' under noise `eps_next`; returns the loss and Q1 (B, 1).
pub fn critic_loss(
    critic: &SacCritic,
    target: &SacCritic,
    actor: &GaussianPolicy,
    batch: &SacBatch,
    alpha: Tensor<2>,
    eps_next: Tensor<2>,
    cfg: &SacConfig,
) -> (Tensor<1>, Tensor<2>) {
    let (next_action, next_log_prob) = actor.sample(batch.next_state.clone(), eps_next, cfg);
    let (t1, t2) = target.forward(batch.next_state.clone(), next_action.detach());
    let soft = t1.min_pair(t2) - next_log_prob.detach() * alpha;
    let y = (batch.reward.clone() + batch.discount.clone().mul_scalar(cfg.gamma) * soft).detach();
    let (q1, q2) = critic.forward(batch.state.clone(), batch.action.clone());
    (mse(q1.clone(), y.clone()) + mse(q2, y), q1)
}

/// mean(α·log π(a|s) − min Q(s, a)) for the reparameterised sample a under noise `eps`; returns
/// the loss and log π (B, 1).
pub fn actor_loss(
    actor: &GaussianPolicy,
    critic: &SacCritic,
    state: Tensor<2>,
    alpha: Tensor<2>,
    eps: Tensor<2>,
    cfg: &SacConfig,
) -> (Tensor<1>, Tensor<2>) {
    let (sampled, log_prob) = actor.sample(state.clone(), eps, cfg);
    let (p1, p2) = critic.forward(state, sampled);
    (
        (log_prob.clone() * alpha - p1.min_pair(p2)).mean(),
        log_prob,
    )
}

/// −α · mean(log π + H̄), α = exp(log α), as V-D4RL's SAC: raises α while the policy's entropy
/// is below the target H̄.
pub fn temperature_loss(
    temperature: &Temperature,
    log_prob: Tensor<2>,
    target_entropy: f64,
) -> Tensor<1> {
    -(temperature.alpha() * log_prob.detach().add_scalar(target_entropy).mean())
}

/// The learner: networks, target, temperature and their optimizers.
struct Sac {
    actor: Trained<GaussianPolicy>,
    critic: Trained<SacCritic>,
    target: Target<SacCritic>,
    temperature: Trained<Temperature>,
    target_entropy: f64,
    device: Device,
}

/// Sums over one evaluation interval's updates, kept on the device so that the per-update
/// loop never waits for a read-back; read once per interval for `metrics.jsonl`.
#[derive(Default)]
struct UpdateTotals {
    updates: u64,
    /// critic loss, actor loss, temperature, −log π, Q1 on the batch: each (1,).
    sums: Option<[Tensor<1>; 5]>,
}

/// [`UpdateTotals`] in a checkpoint written at a stop between two evaluations: the sums' f32
/// bit patterns, so that the resumed interval's means are the uninterrupted run's.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
struct SavedTotals {
    updates: u64,
    sum_bits: Option<[u32; 5]>,
}

impl UpdateTotals {
    fn saved(&self) -> SavedTotals {
        SavedTotals {
            updates: self.updates,
            sum_bits: self.sums.as_ref().map(|sums| {
                sums.clone()
                    .map(|t| to_vec(t.unsqueeze::<2>())[0].to_bits())
            }),
        }
    }

    fn restore(saved: &SavedTotals, device: &Device) -> Self {
        UpdateTotals {
            updates: saved.updates,
            sums: saved.sum_bits.map(|bits| {
                bits.map(|b| {
                    Tensor::<1>::from_data(TensorData::new(vec![f32::from_bits(b)], [1]), device)
                })
            }),
        }
    }

    fn add(&mut self, values: [Tensor<1>; 5]) {
        self.updates += 1;
        self.sums = Some(match self.sums.take() {
            Some(sums) => {
                let mut it = values.into_iter();
                sums.map(|s| s + it.next().unwrap())
            }
            None => values,
        });
    }

    /// Interval means, in the order of `sums`; `None` where there were no updates.
    fn means(self) -> [Option<f64>; 5] {
        let n = self.updates as f64;
        match self.sums {
            Some(sums) => sums.map(|t| Some(to_vec(t.unsqueeze::<2>())[0] as f64 / n)),
            None => [None; 5],
        }
    }
}

impl Sac {
    fn new(s: usize, a: usize, cfg: &SacConfig, device: &Device) -> Self {
        let mut rng = rng_for(cfg.seed, stream::SAC_INIT, 0);
        let actor = GaussianPolicy {
            net: mlp(s, 2 * a, cfg, &mut rng, device),
        };
        let critic = SacCritic {
            q1: mlp(s + a, 1, cfg, &mut rng, device),
            q2: mlp(s + a, 1, cfg, &mut rng, device),
        };
        let target = Target::copy_of(&critic);
        let log_alpha: Tensor<1> = Tensor::from_data(
            TensorData::new(vec![cfg.init_temperature.ln() as f32], [1]),
            device,
        );
        let temperature = Temperature {
            log_alpha: Param::from_tensor(log_alpha),
        };
        let adam = || crate::optim::adam(cfg.adam_eps);
        Sac {
            actor: Trained::new(actor, adam(), cfg.lr),
            critic: Trained::new(critic, adam(), cfg.lr),
            target,
            temperature: Trained::new(temperature, adam(), cfg.lr),
            target_entropy: -(a as f64),
            device: device.clone(),
        }
    }

    /// The checkpoint's contents, once for saving and loading (the target was `target` in
    /// older checkpoints).
    fn parts(&mut self, p: &mut impl crate::model::params::CheckpointParts) -> Result<()> {
        p.trained("actor", &mut self.actor)?;
        p.trained("critic", &mut self.critic)?;
        p.target("critic_target", &["target"], &mut self.target)?;
        p.trained("temperature", &mut self.temperature)
    }

    fn update(
        &mut self,
        batch: &ReplayBatch,
        rng: &mut impl Rng,
        cfg: &SacConfig,
        totals: &mut UpdateTotals,
    ) {
        let (b, a) = (batch.size, batch.action_dim);
        let d = &self.device;
        let batch = SacBatch {
            state: matrix(&batch.state, b, batch.state_dim, d),
            action: matrix(&batch.action, b, a, d),
            reward: matrix(&batch.reward, b, 1, d),
            discount: matrix(&batch.discount, b, 1, d),
            next_state: matrix(&batch.next_state, b, batch.state_dim, d),
        };
        // (1, 1): broadcasts over the batch without a read-back.
        let alpha = self.temperature.alpha().detach().unsqueeze::<2>();

        let eps_next = normal_noise(rng, b, a, d);
        let (critic_loss, q1) = critic_loss(
            &self.critic,
            &self.target,
            &self.actor,
            &batch,
            alpha.clone(),
            eps_next,
            cfg,
        );
        let mut grads = critic_loss.backward();
        self.critic
            .step(GradientsParams::from_module(&mut grads, &*self.critic));

        let eps = normal_noise(rng, b, a, d);
        let (actor_loss, log_prob) = actor_loss(
            &self.actor,
            &self.critic,
            batch.state,
            alpha.clone(),
            eps,
            cfg,
        );
        let mut grads = actor_loss.backward();
        self.actor
            .step(GradientsParams::from_module(&mut grads, &*self.actor));

        let log_prob = log_prob.detach();
        let temperature_loss =
            temperature_loss(&self.temperature, log_prob.clone(), self.target_entropy);
        let mut grads = temperature_loss.backward();
        self.temperature
            .step(GradientsParams::from_module(&mut grads, &*self.temperature));
        self.target.polyak_from(&self.critic, cfg.tau);

        totals.add([
            critic_loss.detach(),
            actor_loss.detach(),
            alpha.reshape([1]),
            log_prob.mean().neg(),
            q1.detach().mean(),
        ]);
    }

    /// The actor as plain numbers (for `vbpr collect` and evaluation without a backend).
    fn policy_file(
        &self,
        task: &str,
        step: u64,
        eval_return: f64,
        s: usize,
        a: usize,
    ) -> MlpPolicyFile {
        MlpPolicyFile {
            task: task.to_string(),
            step,
            eval_return,
            action_dim: a,
            state_dim: s,
            layers: self.actor.net.layers.iter().map(dense_layer).collect(),
        }
    }

    fn save(&mut self, dir: &Path) -> Result<()> {
        self.parts(&mut crate::model::params::SaveParts(dir))
    }

    fn load(mut self, dir: &Path) -> Result<Self> {
        self.parts(&mut crate::model::params::LoadParts(dir))?;
        Ok(self)
    }
}

/// Transitions on state, appended in order; written whole into checkpoints.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct StateReplay {
    pub state_dim: usize,
    pub action_dim: usize,
    pub state: Vec<f32>,
    pub action: Vec<f32>,
    pub reward: Vec<f32>,
    pub discount: Vec<f32>,
    pub next_state: Vec<f32>,
}

struct ReplayBatch {
    size: usize,
    state_dim: usize,
    action_dim: usize,
    state: Vec<f32>,
    action: Vec<f32>,
    reward: Vec<f32>,
    discount: Vec<f32>,
    next_state: Vec<f32>,
}

impl StateReplay {
    fn new(state_dim: usize, action_dim: usize) -> Self {
        StateReplay {
            state_dim,
            action_dim,
            ..Default::default()
        }
    }
    fn len(&self) -> usize {
        self.reward.len()
    }
    fn push(&mut self, s: &[f32], a: &[f32], r: f64, d: f64, s2: &[f32]) {
        self.state.extend_from_slice(s);
        self.action.extend_from_slice(a);
        self.reward.push(r as f32);
        self.discount.push(d as f32);
        self.next_state.extend_from_slice(s2);
    }
    fn sample(&self, size: usize, rng: &mut impl Rng) -> ReplayBatch {
        let (s, a) = (self.state_dim, self.action_dim);
        let mut b = ReplayBatch {
            size,
            state_dim: s,
            action_dim: a,
            state: Vec::with_capacity(size * s),
            action: Vec::with_capacity(size * a),
            reward: Vec::with_capacity(size),
            discount: Vec::with_capacity(size),
            next_state: Vec::with_capacity(size * s),
        };
        for _ in 0..size {
            let i = rng.random_range(0..self.len());
            b.state.extend_from_slice(&self.state[i * s..][..s]);
            b.action.extend_from_slice(&self.action[i * a..][..a]);
            b.reward.push(self.reward[i]);
            b.discount.push(self.discount[i]);
            b.next_state
                .extend_from_slice(&self.next_state[i * s..][..s]);
        }
        b
    }
    /// Little-endian f32 arrays after a header of counts (JSON would be 5x larger and slower).
    fn write(&self, path: &Path) -> Result<()> {
        let mut bytes = Vec::new();
        for n in [self.state_dim, self.action_dim, self.len()] {
            bytes.extend_from_slice(&(n as u64).to_le_bytes());
        }
        for part in [
            &self.state,
            &self.action,
            &self.reward,
            &self.discount,
            &self.next_state,
        ] {
            for v in part.iter() {
                bytes.extend_from_slice(&v.to_le_bytes());
            }
        }
        crate::metrics::write_atomic(path, &bytes)
    }
    pub fn read(path: &Path) -> Result<Self> {
        let bytes =
            std::fs::read(path).with_context(|| format!("{}: cannot read", path.display()))?;
        let header = |k: usize| -> Result<usize> {
            let b = bytes
                .get(k * 8..k * 8 + 8)
                .with_context(|| format!("{}: truncated replay header", path.display()))?;
            Ok(u64::from_le_bytes(b.try_into().unwrap()) as usize)
        };
        let (s, a, n) = (header(0)?, header(1)?, header(2)?);
        let sizes = [n * s, n * a, n, n, n * s];
        if bytes.len() != 24 + 4 * sizes.iter().sum::<usize>() {
            bail!("{}: replay file is truncated or corrupt", path.display());
        }
        let mut at = 24;
        let mut take = |len: usize| -> Vec<f32> {
            let v = bytes[at..at + 4 * len]
                .chunks_exact(4)
                .map(|c| f32::from_le_bytes(c.try_into().unwrap()))
                .collect();
            at += 4 * len;
            v
        };
        Ok(StateReplay {
            state_dim: s,
            action_dim: a,
            state: take(sizes[0]),
            action: take(sizes[1]),
            reward: take(sizes[2]),
            discount: take(sizes[3]),
            next_state: take(sizes[4]),
        })
    }
}

#[derive(Clone, Debug, Serialize, Deserialize)]
struct SacState {
    step: u64,
    episode: u64,
    next_eval: u64,
    /// Returns of the episodes finished since the last evaluation.
    recent_returns: Vec<f64>,
    /// The interval's update sums, in a checkpoint written at a stop (periodic checkpoints
    /// follow an evaluation, where the interval ends).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    totals: Option<SavedTotals>,
    wall_s: f64,
}

crate::counters_with_wall_time!(SacState, step);

pub const REPLAY_FILE: &str = "replay.bin";

/// Train SAC on state: set up, play episodes (one update per agent step after the seed steps),
/// evaluate and checkpoint at the first episode end after every `eval_every` steps.
pub fn train(args: &SacArgs) -> Result<Vec<ReturnsLine>> {
    let mut ws = Workspace::new(args)?;
    let mut lines = Vec::new();
    while ws.folder.state.step < ws.cfg.steps {
        ws.episode()?;
        if ws.folder.state.step >= ws.folder.state.next_eval || ws.folder.state.step >= ws.cfg.steps
        {
            lines.push(ws.evaluate()?);
        }
        // At an episode's end (the env server's state cannot be saved mid-episode).
        ws.boundary()?;
    }
    if let Some(b) = &ws.folder.bar {
        b.finish();
    }
    ws.server.close()?;
    Ok(lines)
}

/// A running SAC training.
struct Workspace<'a> {
    args: &'a SacArgs,
    cfg: &'a SacConfig,
    device: Device,
    server: EnvServer,
    state_dim: usize,
    action_dim: usize,
    sac: Sac,
    /// The lock, the counters, checkpoints, the bar.
    folder: RunFolder<SacState>,
    replay: StateReplay,
    log: JsonlWriter,
    metrics: JsonlWriter,
    totals: UpdateTotals,
}

impl<'a> Workspace<'a> {
    fn new(args: &'a SacArgs) -> Result<Self> {
        let cfg = &args.config;
        if cfg.batch_size == 0
            || cfg.eval_every == 0
            || cfg.hidden_layers == 0
            || cfg.episode_steps == 0
        {
            bail!("SAC needs batch_size, eval_every, hidden_layers and episode_steps >= 1");
        }
        if cfg.init_temperature.is_nan()
            || cfg.init_temperature <= 0.0
            || cfg.log_std_min >= cfg.log_std_max
        {
            bail!("SAC needs init_temperature > 0 and log_std_min < log_std_max");
        }
        let out = &args.out;
        let mut folder = RunFolder::open(out, args.resume, "returns.jsonl", "step", || SacState {
            step: 0,
            episode: 0,
            next_eval: cfg.eval_every,
            recent_returns: Vec::new(),
            totals: None,
            wall_s: 0.0,
        })?;
        std::fs::create_dir_all(out.join("checkpoints"))
            .with_context(|| format!("{}: cannot create", out.display()))?;
        let compute = select_device(args.device)?;
        let device = compute.device.clone().autodiff();
        device.seed(cfg.seed);
        let server = EnvServer::spawn(&state_only(
            &args.task,
            env_seed(EnvPurpose::SacEpisode, cfg.seed, 0, 0)?,
        ))?;
        let (s, a) = (server.info.state_dim, server.info.action_dim);
        let mut sac = Sac::new(s, a, cfg, &device);
        let replay = match &folder.resume_from {
            Some(dir) => {
                sac = sac.load(dir)?;
                let replay = StateReplay::read(&dir.join(REPLAY_FILE))?;
                if replay.state_dim != s
                    || replay.action_dim != a
                    || replay.len() as u64 != folder.state.step
                {
                    bail!(
                        "{}: checkpoint's replay buffer does not fit this run",
                        dir.display()
                    );
                }
                replay
            }
            None => StateReplay::new(s, a),
        };
        let step = folder.state.step;
        folder.config(
            &serde_json::json!({ "task": args.task, "algo": "sac", "sac": cfg,
                "device": compute.description, "vbpr_version": crate::version() }),
            args.force,
        )?;
        let log = JsonlWriter::open(&out.join("returns.jsonl"), Some(("iteration", step)))?;
        let metrics = JsonlWriter::open(&out.join("metrics.jsonl"), Some(("step", step)))?;
        folder.show_progress(args.quiet, cfg.steps, "steps");
        let totals = folder
            .state
            .totals
            .take()
            .map_or_else(UpdateTotals::default, |t| {
                UpdateTotals::restore(&t, &device)
            });
        folder.start_clock();
        Ok(Workspace {
            args,
            cfg,
            device,
            server,
            state_dim: s,
            action_dim: a,
            sac,
            folder,
            replay,
            log,
            metrics,
            totals,
        })
    }

    /// One training episode: act (uniformly at random during the seed steps), store the
    /// transition, update once per step.
    fn episode(&mut self) -> Result<()> {
        let (cfg, s, a) = (self.cfg, self.state_dim, self.action_dim);
        let seed = env_seed(
            EnvPurpose::SacEpisode,
            cfg.seed,
            0,
            self.folder.state.episode,
        );
        self.server.reinit(&state_only(&self.args.task, seed?))?;
        let mut obs = self.server.reset()?;
        let mut episode_return = 0.0;
        for _ in 0..cfg.episode_steps {
            let mut rng = rng_for(cfg.seed, stream::SAC_ACT, self.folder.state.step);
            let action: Vec<f32> = if self.folder.state.step < cfg.seed_steps {
                (0..a).map(|_| rng.random_range(-1.0f32..=1.0)).collect()
            } else {
                let st = matrix(&obs.state, 1, s, &self.device);
                let eps = normal_noise(&mut rng, 1, a, &self.device);
                to_vec(self.sac.actor.sample(st, eps, cfg).0.detach())
            };
            let step = self.server.step(&action)?;
            if !step.reward.is_finite() || step.obs.state.iter().any(|v| !v.is_finite()) {
                bail!(
                    "{}: env returned a non-finite reward or state at step {}",
                    self.args.task,
                    self.folder.state.step
                );
            }
            self.replay.push(
                &obs.state,
                &action,
                step.reward,
                step.discount,
                &step.obs.state,
            );
            episode_return += step.reward;
            obs = step.obs;
            self.folder.state.step += 1;
            if self.folder.state.step > cfg.seed_steps {
                let mut rng = rng_for(cfg.seed, stream::SAC_UPDATE, self.folder.state.step);
                let batch = self.replay.sample(cfg.batch_size, &mut rng);
                self.sac.update(&batch, &mut rng, cfg, &mut self.totals);
            }
            if let Some(b) = &self.folder.bar {
                b.set_position(self.folder.state.step);
            }
            if step.last || self.folder.state.step >= cfg.steps {
                break;
            }
        }
        self.folder.state.episode += 1;
        self.folder.state.recent_returns.push(episode_return);
        Ok(())
    }

    /// Networks, optimisers, replay buffer and counters.
    fn snapshot(&mut self) -> Result<()> {
        let (sac, replay) = (&mut self.sac, &self.replay);
        self.folder.checkpoint(|tmp| save(sac, replay, tmp))
    }

    /// Between two episodes: a stop asked for by a signal, or the wall-clock interval passed —
    /// the checkpoint, with the interval's sums so far (then, at a stop,
    /// [`crate::interrupt::Interrupted`]).
    fn boundary(&mut self) -> Result<()> {
        if !self.folder.boundary_due() {
            return Ok(());
        }
        self.folder.state.totals = Some(self.totals.saved());
        let (sac, replay) = (&mut self.sac, &self.replay);
        let result = self.folder.boundary(|tmp| save(sac, replay, tmp));
        self.folder.state.totals = None;
        result
    }

    /// Evaluate the current actor, write its policy file, the interval's metrics and a
    /// checkpoint (with the replay buffer).
    fn evaluate(&mut self) -> Result<ReturnsLine> {
        let (cfg, out) = (self.cfg, &self.args.out);
        let (s, a) = (self.state_dim, self.action_dim);
        let step = self.folder.state.step;
        let seeds: Vec<u64> = (0..cfg.eval_episodes.max(1) as u64)
            .map(|e| env_seed(EnvPurpose::SacEval, cfg.seed, step, e))
            .collect::<Result<_>>()?;
        let policy = self.sac.policy_file(&self.args.task, step, f64::NAN, s, a);
        let returns = evaluate(
            &self.args.task,
            &seeds,
            cfg.workers,
            cfg.episode_steps,
            |x| policy.act(x),
        )?;
        let eval_return = returns.iter().sum::<f64>() / returns.len() as f64;
        let recent = std::mem::take(&mut self.folder.state.recent_returns);
        let name = format!("step-{step:07}");
        let line = ReturnsLine {
            iteration: step,
            eval_return: Some(eval_return),
            train_return_mean: recent.iter().sum::<f64>() / recent.len().max(1) as f64,
            train_return_max: recent.iter().cloned().fold(f64::MIN, f64::max),
            agent_steps: step,
            wall_s: self.folder.wall_s(),
            checkpoint: Some(name.clone()),
        };
        let file = MlpPolicyFile {
            eval_return,
            ..policy
        };
        crate::config::write_json(&super::checkpoint_file(out, &name), &file)?;
        crate::config::write_json(&out.join(POLICY_FILE), &file)?;
        // Means over the interval's updates; null where there were none (seed steps). An
        // interval always ends here, before a checkpoint, so the sums need no saving.
        let t = std::mem::take(&mut self.totals);
        let updates = t.updates;
        let [critic_loss, actor_loss, temperature, entropy, q_mean] = t.means();
        self.metrics.write(&serde_json::json!({
            "step": step, "updates": updates, "critic_loss": critic_loss,
            "actor_loss": actor_loss, "temperature": temperature,
            "entropy": entropy, "q_mean": q_mean,
        }))?;
        while self.folder.state.next_eval <= step {
            self.folder.state.next_eval += cfg.eval_every;
        }
        self.folder.state.wall_s = line.wall_s;
        // The log first: a resume from an older checkpoint drops lines past it.
        self.log.write(&line)?;
        self.snapshot()?;
        if let Some(b) = &self.folder.bar {
            b.set_message(format!("SAC {} eval {eval_return:.1}", self.args.task));
        }
        Ok(line)
    }
}

/// A SAC run's checkpoint files: networks, optimisers and the replay buffer.
fn save(sac: &mut Sac, replay: &StateReplay, tmp: &std::path::Path) -> Result<()> {
    sac.save(tmp)?;
    replay.write(&tmp.join(REPLAY_FILE))
}
