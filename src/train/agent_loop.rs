//! `vbpr train`: an offline agent (DrQ+BC, DrQ+CQL or BC) on a pretrained BPR encoder — frozen
//! whole (`--freeze all`) or up to its convolutions (`--freeze conv`) — or on an encoder trained
//! from scratch through the critic (V-D4RL's baselines). Evaluates in dm_control as it trains.
//!
//! With a frozen encoder the agent pays for it as little as it can: without augmentation every
//! observation is encoded once and the heads train on cached features; with augmentation the
//! encoder runs forward only (no graph, no gradient) on each augmented batch.

use super::checkpoint;
use super::tensors;
use crate::agent::drqbc::FeatureBatch;
use crate::agent::drqcql::{CqlNoise, CqlSettings};
use crate::agent::networks::{normal_noise, polyak, uniform_noise, SigmaSchedule};
use crate::agent::{bc, drqbc, drqcql, Actor, Algo, Critic, HeadsConfig};
use crate::config::write_json;
use crate::data::{resolve_dataset, sample_shifts, FrameStore, StoreOptions};
use crate::device::{select_device, DeviceChoice};
use crate::env::distraction::Distraction;
use crate::env::eval::{run_eval, EvalArgs};
use crate::env::policy::PolicySpec;
use crate::metrics::JsonlWriter;
use crate::model::{Encoder, EncoderConfig};
use crate::objective::effective_dimension;
use crate::rng::{rng_for, stream};
use anyhow::{bail, Context, Result};
use burn::module::Module;
use burn::optim::{AdamConfig, GradientsParams, ModuleOptimizer};
use burn::tensor::{Device, Tensor};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use std::time::Instant;

/// Agent settings (`configs/<algo>.json`; those files are the defaults, embedded here).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AgentConfig {
    pub algo: Algo,
    /// Gradient updates (V-D4RL counts loop steps: 1.1M steps = 550k updates).
    pub steps: u64,
    pub batch_size: usize,
    pub lr: f64,
    pub seed: u64,
    pub nstep: usize,
    pub gamma: f32,
    /// Polyak rate of the target critic.
    pub tau: f64,
    /// TD3+BC's α: λ = α / mean|Q|.
    pub alpha: f64,
    pub sigma: SigmaSchedule,
    pub sigma_clip: f64,
    pub hidden_dim: usize,
    /// Trunk width when the heads sit on conv features.
    pub trunk_dim: usize,
    pub augment: bool,
    pub pad: usize,
    pub cql: CqlSettings,
    /// Evaluate every K updates (0 = never); also at update 0 and at the end.
    pub eval_every: u64,
    pub eval_episodes: usize,
    pub eval_distractions: Vec<String>,
    pub eval_max_steps: usize,
    pub log_every: u64,
    pub zeta_every: u64,
    pub zeta_batch: usize,
    pub zeta_epsilon: f64,
    pub checkpoint_every: u64,
    /// Cache frozen 256-d features when there is no augmentation.
    pub cache_features: bool,
}

impl AgentConfig {
    /// The shipped defaults of an algorithm.
    pub fn defaults(algo: Algo) -> Self {
        let text = match algo {
            Algo::Drqbc => include_str!("../../configs/drqbc.json"),
            Algo::Drqcql => include_str!("../../configs/drqcql.json"),
            Algo::Bc => include_str!("../../configs/bc.json"),
        };
        serde_json::from_str(text).expect("shipped config parses")
    }

    /// Defaults of `algo` overlaid with the keys of a JSON file.
    pub fn from_file(algo: Algo, path: &Path) -> Result<Self> {
        let mut base = serde_json::to_value(Self::defaults(algo))?;
        let text = std::fs::read_to_string(path)
            .with_context(|| format!("{}: cannot read config", path.display()))?;
        let over: serde_json::Value = serde_json::from_str(&text)
            .map_err(|e| anyhow::anyhow!("{}: invalid JSON ({e})", path.display()))?;
        let Some(over) = over.as_object() else {
            bail!("{}: a config is a JSON object", path.display())
        };
        for (k, v) in over {
            if base.get(k).is_none() {
                bail!("{}: unknown key '{k}'", path.display());
            }
            base[k] = v.clone();
        }
        let cfg: Self = serde_json::from_value(base)
            .map_err(|e| anyhow::anyhow!("{}: invalid config ({e})", path.display()))?;
        if cfg.algo != algo {
            bail!(
                "{}: config is for algo {}, not {}",
                path.display(),
                cfg.algo.name(),
                algo.name()
            );
        }
        Ok(cfg)
    }
}

/// A named budget from `configs/budgets.json`: (BPR updates, agent updates).
pub fn budget(name: &str) -> Result<(u64, u64)> {
    let all: serde_json::Value =
        serde_json::from_str(include_str!("../../configs/budgets.json")).expect("budgets parse");
    let Some(b) = all.get(name) else {
        bail!(
            "unknown budget '{name}': expected one of {}",
            all.as_object()
                .unwrap()
                .keys()
                .cloned()
                .collect::<Vec<_>>()
                .join(", ")
        )
    };
    Ok((
        b["bpr_steps"].as_u64().unwrap(),
        b["agent_steps"].as_u64().unwrap(),
    ))
}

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
}

impl ReprKind {
    pub fn heads(self, enc: &EncoderConfig, cfg: &AgentConfig, action_dim: usize) -> HeadsConfig {
        match self {
            ReprKind::Frozen => HeadsConfig {
                input_dim: enc.feature_dim,
                trunk_dim: None,
                hidden_dim: cfg.hidden_dim,
                action_dim,
            },
            _ => HeadsConfig {
                input_dim: enc.repr_dim(),
                trunk_dim: Some(cfg.trunk_dim),
                hidden_dim: cfg.hidden_dim,
                action_dim,
            },
        }
    }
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
    }
}

/// What `vbpr eval --policy RUN_DIR` loads: `policy/policy.json` + `encoder.bpk` + `actor.bpk`.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct PolicyCard {
    pub algo: Algo,
    pub kind: ReprKind,
    pub encoder: EncoderConfig,
    pub heads: HeadsConfig,
    pub task: String,
    pub update: u64,
}

pub const POLICY_DIR: &str = "policy";

pub fn save_policy(out: &Path, card: &PolicyCard, encoder: &Encoder, actor: &Actor) -> Result<()> {
    let tmp = out.join("policy.tmp");
    let dir = out.join(POLICY_DIR);
    if tmp.exists() {
        std::fs::remove_dir_all(&tmp)?;
    }
    std::fs::create_dir_all(&tmp)?;
    checkpoint::save_module(encoder, &tmp, "encoder")?;
    checkpoint::save_module(actor, &tmp, "actor")?;
    write_json(&tmp.join("policy.json"), card)?;
    if dir.exists() {
        std::fs::remove_dir_all(&dir)?;
    }
    std::fs::rename(&tmp, &dir)
        .with_context(|| format!("{}: cannot move policy into place", dir.display()))
}

/// Load a saved policy (a run directory or its `policy/` directory) on `device`.
pub fn load_policy(dir: &Path, device: &Device) -> Result<(PolicyCard, Encoder, Actor)> {
    let dir = if dir.join(POLICY_DIR).join("policy.json").is_file() {
        dir.join(POLICY_DIR)
    } else {
        dir.to_path_buf()
    };
    let card_path = dir.join("policy.json");
    if !card_path.is_file() {
        bail!("{}: no trained policy here (no policy/policy.json; policies are written by `vbpr train`)", dir.display());
    }
    let card: PolicyCard = crate::config::load_json(&card_path)?;
    let mut rng = rng_for(0, stream::INIT, 0);
    let encoder = checkpoint::load_module(
        Encoder::new(&card.encoder, &mut rng, device),
        &dir,
        "encoder",
    )?;
    let actor = checkpoint::load_module(Actor::new(&card.heads, &mut rng, device), &dir, "actor")?;
    Ok((card, encoder, actor))
}

#[derive(Clone, Debug)]
pub enum EncoderChoice {
    Scratch,
    Pretrained(PathBuf),
}

#[derive(Clone, Debug)]
pub struct TrainArgs {
    pub dataset: String,
    pub data_dir: Option<PathBuf>,
    pub encoder: EncoderChoice,
    /// With a pretrained encoder: freeze all of it (true) or only its convolutions.
    pub freeze_all: bool,
    pub config: AgentConfig,
    pub device: DeviceChoice,
    pub out: Option<PathBuf>,
    pub resume: bool,
    pub quiet: bool,
    /// dm_control task for evaluation, when the dataset name does not say it.
    pub task: Option<String>,
    pub backgrounds: Option<PathBuf>,
    pub eval_workers: usize,
}

/// One line of `metrics.jsonl`.
#[derive(Serialize)]
struct Metrics {
    update: u64,
    critic_loss: Option<f64>,
    actor_loss: f64,
    q_mean: Option<f64>,
    lambda: Option<f64>,
    sigma: f64,
    updates_per_s: f64,
    elapsed_s: f64,
    #[serde(skip_serializing_if = "Option::is_none")]
    zeta: Option<usize>,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
struct AgentState {
    update: u64,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct TrainSummary {
    pub out_dir: PathBuf,
    pub updates: u64,
    pub final_actor_loss: Option<f64>,
    pub final_critic_loss: Option<f64>,
    pub last_eval: Vec<(String, f64, f64)>,
    pub updates_per_s: f64,
    pub device: String,
    /// Seconds spent in gradient updates and in evaluation (this invocation).
    pub train_s: f64,
    pub eval_s: f64,
}

/// The trainable parts of an agent and their optimizers.
pub struct Agent {
    pub kind: ReprKind,
    pub algo: Algo,
    pub encoder: Encoder,
    pub actor: Actor,
    pub critic: Critic,
    pub target: Critic,
    actor_opt: ModuleOptimizer,
    critic_opt: ModuleOptimizer,
    encoder_opt: ModuleOptimizer,
}

/// Per-update statistics as tensors (read back only when logged).
pub struct UpdateStats {
    pub critic_loss: Option<Tensor<1>>,
    pub actor_loss: Tensor<1>,
    pub q_mean: Option<Tensor<1>>,
    pub lambda: Option<Tensor<1>>,
}

/// Noise for one update, drawn on the CPU from the update's generator.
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

impl Agent {
    pub fn new(
        kind: ReprKind,
        algo: Algo,
        encoder: Encoder,
        heads: &HeadsConfig,
        seed: u64,
        device: &Device,
    ) -> Self {
        let mut rng = rng_for(seed, stream::INIT, 1);
        let actor = Actor::new(heads, &mut rng, device);
        let critic = Critic::new(heads, &mut rng, device);
        let target = critic.clone().no_grad();
        let encoder = if kind.frozen() {
            encoder.no_grad()
        } else {
            encoder
        };
        Agent {
            kind,
            algo,
            encoder,
            actor,
            critic,
            target,
            actor_opt: AdamConfig::new().init(),
            critic_opt: AdamConfig::new().init(),
            encoder_opt: AdamConfig::new().init(),
        }
    }

    /// The losses of one update (no parameter change): what the golden tests check.
    pub fn losses(
        &self,
        batch: &FeatureBatch,
        sigma: f64,
        cfg: &AgentConfig,
        noise: UpdateNoise,
    ) -> UpdateStats {
        let (clip, alpha) = (cfg.sigma_clip, cfg.alpha);
        match self.algo {
            Algo::Bc => UpdateStats {
                critic_loss: None,
                actor_loss: bc::actor_loss(
                    &self.actor,
                    batch.features.clone(),
                    batch.action.clone(),
                    sigma,
                    clip,
                    noise.actor,
                ),
                q_mean: None,
                lambda: None,
            },
            Algo::Drqbc | Algo::Drqcql => {
                let c = self.critic_loss(batch, sigma, cfg, noise.next, noise.cql);
                let (actor_loss, lambda) = self.actor_loss(batch, sigma, clip, alpha, noise.actor);
                UpdateStats {
                    critic_loss: Some(c.loss),
                    actor_loss,
                    q_mean: Some(c.q1.mean()),
                    lambda,
                }
            }
        }
    }

    fn critic_loss(
        &self,
        batch: &FeatureBatch,
        sigma: f64,
        cfg: &AgentConfig,
        next: Tensor<2>,
        cql: Option<CqlNoise>,
    ) -> drqbc::CriticLoss {
        match (self.algo, cql) {
            (Algo::Drqcql, Some(noise)) => drqcql::critic_loss(
                &self.critic,
                &self.target,
                &self.actor,
                batch,
                sigma,
                cfg.sigma_clip,
                &cfg.cql,
                next,
                noise,
            ),
            _ => drqbc::critic_loss(
                &self.critic,
                &self.target,
                &self.actor,
                batch,
                sigma,
                cfg.sigma_clip,
                next,
            ),
        }
    }

    fn actor_loss(
        &self,
        batch: &FeatureBatch,
        sigma: f64,
        clip: f64,
        alpha: f64,
        noise: Tensor<2>,
    ) -> (Tensor<1>, Option<Tensor<1>>) {
        match self.algo {
            Algo::Drqcql => (
                drqcql::actor_loss(
                    &self.actor,
                    &self.critic,
                    batch.features.clone(),
                    sigma,
                    clip,
                    noise,
                ),
                None,
            ),
            _ => {
                let (l, lambda) = drqbc::actor_loss(
                    &self.actor,
                    &self.critic,
                    batch.features.clone(),
                    batch.action.clone(),
                    sigma,
                    clip,
                    alpha,
                    noise,
                );
                (l, Some(lambda))
            }
        }
    }

    /// One gradient update of every trainable part (V-D4RL's order: critic, then actor on the
    /// updated critic, then the target).
    pub fn update(
        &mut self,
        batch: &FeatureBatch,
        sigma: f64,
        cfg: &AgentConfig,
        noise: UpdateNoise,
    ) -> UpdateStats {
        let lr = cfg.lr;
        let train_encoder = !self.kind.frozen();
        match self.algo {
            Algo::Bc => {
                let loss = bc::actor_loss(
                    &self.actor,
                    batch.features.clone(),
                    batch.action.clone(),
                    sigma,
                    cfg.sigma_clip,
                    noise.actor,
                );
                let mut grads = loss.backward();
                let actor_grads = GradientsParams::from_module(&mut grads, &self.actor);
                self.actor = self.actor_opt.step(lr, self.actor.clone(), actor_grads);
                if train_encoder {
                    let g = GradientsParams::from_module(&mut grads, &self.encoder);
                    self.encoder = self.encoder_opt.step(lr, self.encoder.clone(), g);
                }
                UpdateStats {
                    critic_loss: None,
                    actor_loss: loss,
                    q_mean: None,
                    lambda: None,
                }
            }
            Algo::Drqbc | Algo::Drqcql => {
                let c = self.critic_loss(batch, sigma, cfg, noise.next, noise.cql);
                let mut grads = c.loss.backward();
                let critic_grads = GradientsParams::from_module(&mut grads, &self.critic);
                self.critic = self.critic_opt.step(lr, self.critic.clone(), critic_grads);
                if train_encoder {
                    let g = GradientsParams::from_module(&mut grads, &self.encoder);
                    self.encoder = self.encoder_opt.step(lr, self.encoder.clone(), g);
                }
                let (actor_loss, lambda) =
                    self.actor_loss(batch, sigma, cfg.sigma_clip, cfg.alpha, noise.actor);
                let mut grads = actor_loss.backward();
                let actor_grads = GradientsParams::from_module(&mut grads, &self.actor);
                self.actor = self.actor_opt.step(lr, self.actor.clone(), actor_grads);
                self.target = polyak(self.target.clone(), &self.critic, cfg.tau);
                UpdateStats {
                    critic_loss: Some(c.loss.detach()),
                    actor_loss: actor_loss.detach(),
                    q_mean: Some(c.q1.mean().detach()),
                    lambda,
                }
            }
        }
    }

    fn save(&self, dir: &Path) -> Result<()> {
        use checkpoint::{save_module, save_optim};
        save_module(&self.actor, dir, "actor")?;
        save_module(&self.critic, dir, "critic")?;
        save_module(&self.target, dir, "target")?;
        save_optim(&self.actor_opt, dir, "actor")?;
        save_optim(&self.critic_opt, dir, "critic")?;
        if !self.kind.frozen() {
            save_module(&self.encoder, dir, "encoder")?;
            save_optim(&self.encoder_opt, dir, "encoder")?;
        }
        Ok(())
    }

    fn load(mut self, dir: &Path) -> Result<Self> {
        use checkpoint::{load_module, load_optim};
        self.actor = load_module(self.actor, dir, "actor")?;
        self.critic = load_module(self.critic, dir, "critic")?;
        self.target = load_module(self.target, dir, "target")?.no_grad();
        self.actor_opt = load_optim(self.actor_opt, dir, "actor")?;
        self.critic_opt = load_optim(self.critic_opt, dir, "critic")?;
        if !self.kind.frozen() {
            self.encoder = load_module(self.encoder, dir, "encoder")?;
            self.encoder_opt = load_optim(self.encoder_opt, dir, "encoder")?;
        }
        Ok(self)
    }
}

/// Frozen 256-d features of every observation in the store, computed once: entry `r` is the
/// feature of the stack ending just before row `r` (so sample `i` uses `r = i`, its next
/// observation `r = i + n`).
pub struct FeatureCache {
    dim: usize,
    values: Vec<f32>,
}

impl FeatureCache {
    pub fn build(store: &FrameStore, encoder: &Encoder, device: &Device, quiet: bool) -> Self {
        let dim = encoder.norm.gamma.dims()[0];
        let rows = store.rows();
        let mut values = vec![0f32; (rows + 1) * dim];
        let (c, s) = (store.obs_channels(), store.image_size());
        let obs_bytes = c * s * s;
        let wanted: Vec<(usize, usize)> = store
            .episodes()
            .iter()
            .enumerate()
            .flat_map(|(e, ep)| (ep.start + 1..=ep.start + ep.len).map(move |r| (r, e)))
            .collect();
        let bar =
            (!quiet).then(|| crate::progress::bar(wanted.len() as u64, "observations encoded"));
        for chunk in wanted.chunks(128) {
            let mut bytes = vec![0u8; chunk.len() * obs_bytes];
            for (j, &(r, e)) in chunk.iter().enumerate() {
                store.write_stack_before(r, e, &mut bytes[j * obs_bytes..][..obs_bytes]);
            }
            let f = encoder
                .forward(tensors::pixels(&bytes, [chunk.len(), c, s, s], device))
                .detach();
            let f = tensors::to_vec(f);
            for (j, &(r, _)) in chunk.iter().enumerate() {
                values[r * dim..][..dim].copy_from_slice(&f[j * dim..][..dim]);
            }
            if let Some(b) = &bar {
                b.inc(chunk.len() as u64);
            }
        }
        if let Some(b) = bar {
            b.finish_and_clear();
        }
        FeatureCache { dim, values }
    }

    pub fn gather(&self, rows: impl Iterator<Item = usize>, device: &Device) -> Tensor<2> {
        let mut out = Vec::new();
        let mut n = 0;
        for r in rows {
            out.extend_from_slice(&self.values[r * self.dim..][..self.dim]);
            n += 1;
        }
        tensors::matrix(&out, n, self.dim, device)
    }
}

/// Build the heads' batch for samples `ids`: from the cache, or by encoding (augmented) pixels.
#[allow(clippy::too_many_arguments)]
pub fn feature_batch(
    store: &FrameStore,
    ids: &[usize],
    shifts: Option<(&[crate::data::Shift], &[crate::data::Shift])>,
    pad: usize,
    encoder: &Encoder,
    kind: ReprKind,
    cache: Option<&FeatureCache>,
    device: &Device,
) -> FeatureBatch {
    let b = ids.len();
    let a = store.action_dim();
    let nstep = store.options().nstep;
    let batch = match cache {
        Some(_) => store.batch(ids, None, pad, false),
        None => store.batch(ids, shifts, pad, true),
    };
    let (features, next_features) = match cache {
        Some(cache) => (
            cache.gather(batch.rows.iter().copied(), device),
            cache.gather(batch.rows.iter().map(|r| r + nstep), device),
        ),
        None => {
            let (c, s) = (store.obs_channels(), store.image_size());
            let obs = tensors::pixels(&batch.obs, [b, c, s, s], device);
            let next = tensors::pixels(&batch.next_obs, [b, c, s, s], device);
            (
                features(encoder, kind, obs),
                features(encoder, kind, next).detach(),
            )
        }
    };
    FeatureBatch {
        features,
        next_features,
        action: tensors::matrix(&batch.action, b, a, device),
        reward: tensors::matrix(&batch.reward, b, 1, device),
        discount: tensors::matrix(&batch.discount, b, 1, device),
    }
}

/// Runs its closure when dropped (timing that survives early returns).
struct Defer<F: FnOnce()>(Option<F>);

impl<F: FnOnce()> Drop for Defer<F> {
    fn drop(&mut self) {
        if let Some(f) = self.0.take() {
            f();
        }
    }
}

fn scalar(t: &Option<Tensor<1>>) -> Option<f64> {
    t.as_ref().map(|t| t.clone().into_scalar::<f32>() as f64)
}

pub fn default_out(dataset: &str, algo: Algo, encoder: &EncoderChoice, seed: u64) -> PathBuf {
    let base = super::pretrain::default_out(dataset, seed);
    let tag = match encoder {
        EncoderChoice::Scratch => "scratch",
        EncoderChoice::Pretrained(_) => "bpr",
    };
    base.with_file_name(format!("{}-{tag}-{seed}", algo.name()))
}

pub fn train(args: TrainArgs) -> Result<TrainSummary> {
    let cfg = &args.config;
    if cfg.batch_size == 0 || cfg.log_every == 0 || cfg.checkpoint_every == 0 || cfg.zeta_every == 0
    {
        bail!("batch_size, log_every, checkpoint_every and zeta_every must be at least 1");
    }
    let distractions: Vec<Distraction> = cfg
        .eval_distractions
        .iter()
        .map(|d| Distraction::parse(d))
        .collect::<Result<_>>()?;
    for d in &distractions {
        d.server_json(args.backgrounds.as_ref())?;
    }
    let spec = resolve_dataset(&args.dataset, args.data_dir.as_deref())?;
    let task = match (&args.task, &spec.task) {
        (Some(t), _) | (None, Some(t)) => t.clone(),
        (None, None) => bail!(
            "{}: cannot tell the task from the dataset; pass --task",
            spec.dir.display()
        ),
    };
    let options = StoreOptions {
        frame_stack: 3,
        nstep: cfg.nstep,
        gamma: cfg.gamma,
    };
    let (store, report) = FrameStore::load(&spec.files, spec.format, options)?;
    eprintln!("{}: {report}", spec.dir.display());

    let out = args
        .out
        .clone()
        .unwrap_or_else(|| default_out(&args.dataset, cfg.algo, &args.encoder, cfg.seed));
    let resume_from = checkpoint::prepare_run_dir(&out, args.resume, "metrics.jsonl")?;

    let compute = select_device(args.device)?;
    let device = compute.device.clone().autodiff();
    device.seed(cfg.seed);
    let (kind, encoder, enc_cfg) = match &args.encoder {
        EncoderChoice::Pretrained(dir) => {
            let (encoder, enc_cfg) = super::pretrain::load_encoder(dir, &device)?;
            if enc_cfg.image_size != store.image_size()
                || enc_cfg.in_channels != store.obs_channels()
            {
                bail!(
                    "{}: encoder expects {}px × {} channels, the dataset has {}px × {}",
                    dir.display(),
                    enc_cfg.image_size,
                    enc_cfg.in_channels,
                    store.image_size(),
                    store.obs_channels()
                );
            }
            (
                if args.freeze_all {
                    ReprKind::Frozen
                } else {
                    ReprKind::FrozenConv
                },
                encoder,
                enc_cfg,
            )
        }
        EncoderChoice::Scratch => {
            let enc_cfg = EncoderConfig {
                image_size: store.image_size(),
                in_channels: store.obs_channels(),
                conv_channels: 32,
                feature_dim: 256,
            };
            (
                ReprKind::Scratch,
                Encoder::new(&enc_cfg, &mut rng_for(cfg.seed, stream::INIT, 0), &device),
                enc_cfg,
            )
        }
    };
    let heads = kind.heads(&enc_cfg, cfg, store.action_dim());
    let mut agent = Agent::new(kind, cfg.algo, encoder, &heads, cfg.seed, &device);
    let mut state = AgentState { update: 0 };
    if let Some(dir) = &resume_from {
        state = crate::config::load_json(&dir.join(checkpoint::STATE_FILE))?;
        agent = agent.load(dir)?;
        eprintln!("{}: resuming at update {}", out.display(), state.update);
    }
    write_json(
        &out.join("config.json"),
        &serde_json::json!({
            "vbpr_version": crate::version(),
            "dataset": &spec,
            "task": &task,
            "device": &compute.description,
            "encoder": match &args.encoder { EncoderChoice::Scratch => "scratch".to_string(), EncoderChoice::Pretrained(d) => d.display().to_string() },
            "representation": kind,
            "encoder_config": enc_cfg,
            "heads": heads,
            "transitions": store.len(),
            "agent": cfg,
        }),
    )?;
    let mut metrics =
        JsonlWriter::open(&out.join("metrics.jsonl"), Some(("update", state.update)))?;
    drop(JsonlWriter::open(
        &out.join("eval.jsonl"),
        Some(("update", state.update)),
    )?);

    let cache = (kind == ReprKind::Frozen && !cfg.augment && cfg.cache_features)
        .then(|| FeatureCache::build(&store, &agent.encoder, &device, args.quiet));
    let held_ids = store.sample_ids(
        &mut rng_for(cfg.seed, stream::HELD_BATCH, 0),
        cfg.zeta_batch.max(1),
    );

    let policy_card = |update: u64| PolicyCard {
        algo: cfg.algo,
        kind,
        encoder: enc_cfg,
        heads,
        task: task.clone(),
        update,
    };
    let mut last_eval = Vec::new();
    let eval_s = std::cell::Cell::new(0.0f64);
    let evaluate =
        |agent: &Agent, update: u64, last_eval: &mut Vec<(String, f64, f64)>| -> Result<()> {
            if cfg.eval_every == 0 || cfg.eval_episodes == 0 {
                return Ok(());
            }
            let t = Instant::now();
            let _timer = Defer(Some(|| {
                eval_s.set(eval_s.get() + t.elapsed().as_secs_f64())
            }));
            save_policy(&out, &policy_card(update), &agent.encoder, &agent.actor)?;
            let eval = EvalArgs {
                episodes: cfg.eval_episodes,
                distractions: distractions.clone(),
                seed: cfg.seed,
                workers: args.eval_workers,
                max_steps: cfg.eval_max_steps,
                backgrounds: args.backgrounds.clone(),
                quiet: true,
                update: Some(update),
                ..EvalArgs::new(&task, PolicySpec::Run(out.clone()), out.join("eval.jsonl"))
            };
            let results = run_eval(&eval)?;
            last_eval.clear();
            for d in &distractions {
                let r: Vec<f64> = results
                    .iter()
                    .filter(|r| r.distraction == d.label())
                    .map(|r| r.episode_return)
                    .collect();
                let (m, s) = crate::env::eval::mean_std(&r);
                last_eval.push((d.label(), m, s));
            }
            let line: Vec<String> = last_eval
                .iter()
                .map(|(l, m, s)| format!("{l} {m:.1} ± {s:.1}"))
                .collect();
            eprintln!("eval at update {update}: {}", line.join(", "));
            Ok(())
        };
    // Wall-clock of this invocation; evaluation time is counted apart from it.
    let t_all = Instant::now();
    if state.update == 0 {
        evaluate(&agent, 0, &mut last_eval)?;
    }

    let bar = (!args.quiet).then(|| crate::progress::bar(cfg.steps, "updates"));
    if let Some(b) = &bar {
        b.set_position(state.update);
    }
    let (t0, start) = (Instant::now(), state.update);
    let mut window_t = Instant::now();
    let mut window_n = 0u64;
    let (mut last_actor, mut last_critic) = (None, None);
    let a = store.action_dim();
    let cql_samples = (cfg.algo == Algo::Drqcql).then_some(cfg.cql.num_samples);
    while state.update < cfg.steps {
        let u = state.update;
        let mut rng = rng_for(cfg.seed, stream::TRAIN_STEP, u);
        let ids = store.sample_ids(&mut rng, cfg.batch_size);
        let shifts = cfg.augment.then(|| {
            (
                sample_shifts(&mut rng, cfg.batch_size, cfg.pad),
                sample_shifts(&mut rng, cfg.batch_size, cfg.pad),
            )
        });
        let fb = feature_batch(
            &store,
            &ids,
            shifts.as_ref().map(|(a, b)| (a.as_slice(), b.as_slice())),
            cfg.pad,
            &agent.encoder,
            kind,
            cache.as_ref(),
            &device,
        );
        let noise = UpdateNoise::draw(&mut rng, cfg.batch_size, a, cql_samples, &device);
        let sigma = cfg.sigma.at(u);
        let stats = agent.update(&fb, sigma, cfg, noise);
        state.update += 1;
        window_n += 1;
        let done = state.update == cfg.steps;
        if state.update % cfg.log_every == 0 || done {
            let actor_loss = stats.actor_loss.clone().into_scalar::<f32>() as f64;
            let critic_loss = scalar(&stats.critic_loss);
            if !actor_loss.is_finite() || critic_loss.is_some_and(|c| !c.is_finite()) {
                bail!("{}: losses became non-finite at update {} (actor {actor_loss}, critic {critic_loss:?})", out.display(), state.update);
            }
            let zeta = (state.update % cfg.zeta_every == 0 || done).then(|| {
                let held = feature_batch(
                    &store,
                    &held_ids,
                    None,
                    cfg.pad,
                    &agent.encoder,
                    kind,
                    cache.as_ref(),
                    &device,
                );
                let (feats, action) = (held.features.detach(), held.action);
                let z = match cfg.algo {
                    Algo::Bc => agent.actor.policy.penultimate(match &agent.actor.trunk {
                        Some(t) => t.forward(feats),
                        None => feats,
                    }),
                    _ => agent.critic.penultimate(feats, action),
                }
                .detach();
                let [rows, cols] = z.dims();
                effective_dimension(&tensors::to_vec(z), rows, cols, cfg.zeta_epsilon)
            });
            let dt = window_t.elapsed().as_secs_f64().max(1e-9);
            metrics.write(&Metrics {
                update: state.update,
                critic_loss,
                actor_loss,
                q_mean: scalar(&stats.q_mean),
                lambda: scalar(&stats.lambda),
                sigma,
                updates_per_s: window_n as f64 / dt,
                elapsed_s: t0.elapsed().as_secs_f64(),
                zeta,
            })?;
            (window_t, window_n) = (Instant::now(), 0);
            (last_actor, last_critic) = (Some(actor_loss), critic_loss);
            if let Some(b) = &bar {
                b.set_message(format!(
                    "{} actor {actor_loss:.3}{}",
                    cfg.algo.name(),
                    critic_loss.map_or(String::new(), |c| format!(" critic {c:.3}"))
                ));
            }
        }
        if (cfg.eval_every > 0 && state.update % cfg.eval_every == 0) || done {
            evaluate(&agent, state.update, &mut last_eval)?;
        }
        if state.update % cfg.checkpoint_every == 0 || done {
            checkpoint::save(&out, |tmp| {
                agent.save(tmp)?;
                write_json(&tmp.join(checkpoint::STATE_FILE), &state)
            })
            .with_context(|| format!("{}: writing checkpoint", out.display()))?;
        }
        if let Some(b) = &bar {
            b.set_position(state.update);
        }
    }
    if let Some(b) = bar {
        b.finish();
    }
    // The policy of the final update, for `vbpr eval --policy RUN_DIR`, even without evaluation.
    save_policy(
        &out,
        &policy_card(state.update),
        &agent.encoder,
        &agent.actor,
    )?;
    let summary = TrainSummary {
        out_dir: out.clone(),
        updates: state.update,
        final_actor_loss: last_actor,
        final_critic_loss: last_critic,
        last_eval,
        updates_per_s: (state.update - start) as f64
            / (t_all.elapsed().as_secs_f64() - eval_s.get()).max(1e-9),
        device: compute.description,
        train_s: t_all.elapsed().as_secs_f64() - eval_s.get(),
        eval_s: eval_s.get(),
    };
    write_json(&out.join("summary.json"), &summary)?;
    Ok(summary)
}
