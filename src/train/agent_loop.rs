//! `vbpr train`: an offline agent (DrQ+BC, DrQ+CQL or BC) on a pretrained encoder — frozen
//! whole (`--freeze all`) or up to its convolutions (`--freeze conv`) — or on an encoder trained
//! from scratch through the critic (V-D4RL's baselines), evaluated in dm_control as it trains.
//!
//! The run is a workspace in drqv2's manner: `Workspace::new` sets it up (data, device, agent,
//! resume), `train` is the loop — sample a batch, `agent.update`, then log / evaluate /
//! checkpoint when due — and `finish` writes the final policy and summary. With a frozen encoder
//! and no augmentation every observation is encoded once and the heads train on cached features.

use super::features::{feature_batch, FeatureCache, FeatureSource};
use crate::agent::policy::{save_policy, PolicyCard};
use crate::agent::{Agent, AgentConfig, Algo, ReprKind};
use crate::data::gpu_batch::{gpu_frame_store, GpuFrameStore};
use crate::data::{resolve_dataset, sample_shifts, tensors, FrameStore, StoreOptions};
use crate::device::{select_device, DeviceChoice};
use crate::env::distraction::Distraction;
use crate::eval::eval::{run_eval, EpisodeResult, EvalArgs};
use crate::eval::policy_spec::PolicySpec;
use crate::metrics::JsonlWriter;
use crate::model::{Encoder, EncoderConfig, Layout};
use crate::objective::td3bc::FeatureBatch;
use crate::objective::{rank, Rank};
use crate::rng::{rng_for, stream};
use crate::run_folder::RunFolder;
use crate::schedule::{due, RateWindow};
use anyhow::{bail, Context, Result};
use burn::tensor::{Device, Tensor};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::Instant;

#[derive(Clone, Debug, PartialEq)]
pub enum EncoderChoice {
    Scratch,
    /// A fresh encoder from the run's seed, frozen and never trained: the control that tells
    /// what a pretrained encoder adds over a random projection (`random+drqbc`).
    Random,
    Pretrained(PathBuf),
}

impl std::str::FromStr for EncoderChoice {
    type Err = std::convert::Infallible;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Ok(match s {
            "scratch" => Self::Scratch,
            "random" => Self::Random,
            dir => Self::Pretrained(PathBuf::from(dir)),
        })
    }
}

impl std::fmt::Display for EncoderChoice {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::Scratch => write!(f, "scratch"),
            Self::Random => write!(f, "random"),
            Self::Pretrained(dir) => write!(f, "{}", dir.display()),
        }
    }
}

#[derive(Clone, Debug)]
pub struct TrainArgs {
    pub dataset: String,
    pub data_dir: Option<PathBuf>,
    pub encoder: EncoderChoice,
    /// With a pretrained encoder: freeze all of it (true) or only its convolutions (false);
    /// `None` follows the layout it was pretrained in (paper: all, release: conv).
    pub freeze_all: Option<bool>,
    /// Train a fresh encoder with the BPR loss in the same update as the agent (the BPR
    /// paper's co-training); the agent's heads read its features detached.
    pub cotrain: bool,
    pub config: AgentConfig,
    pub device: DeviceChoice,
    pub out: Option<PathBuf>,
    pub resume: bool,
    /// With `resume`: continue even if the configuration differs from the checkpoint's (the
    /// differences are recorded in config.json).
    pub force: bool,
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
    /// `zeta` (the paper's) and `srank` (Kumar et al.'s), on the lines that compute them.
    #[serde(flatten)]
    rank: Option<Rank>,
    /// Co-training: the BPR loss of the update.
    #[serde(skip_serializing_if = "Option::is_none")]
    bpr_loss: Option<f64>,
}

#[derive(Clone, Debug, Default, Serialize, Deserialize)]
struct AgentState {
    update: u64,
}

impl crate::run_folder::Counters for AgentState {
    fn done(&self) -> u64 {
        self.update
    }
}

/// The last evaluation's return under one eval mode: mean ± std over its episodes.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ModeReturn {
    /// The eval mode's label (`none`, `train:easy`, …).
    pub distraction: String,
    pub mean: f64,
    pub std: f64,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct TrainSummary {
    pub out_dir: PathBuf,
    pub updates: u64,
    pub final_actor_loss: Option<f64>,
    pub final_critic_loss: Option<f64>,
    pub last_eval: Vec<ModeReturn>,
    pub updates_per_s: f64,
    pub device: String,
    /// Seconds spent in gradient updates and in evaluation (this invocation).
    pub train_s: f64,
    pub eval_s: f64,
}

fn scalar(t: &Option<Tensor<1>>) -> Option<f64> {
    t.as_ref().map(|t| t.clone().into_scalar::<f32>() as f64)
}

pub fn default_out(dataset: &str, algo: Algo, encoder: &EncoderChoice, seed: u64) -> PathBuf {
    let tag = match encoder {
        EncoderChoice::Scratch => "scratch",
        EncoderChoice::Random => "random",
        // The objective its card names (`curl`, `sgi`, …); BPR when it has no readable card.
        EncoderChoice::Pretrained(dir) => crate::config::load_json::<super::pretrain::EncoderCard>(
            &dir.join(super::pretrain::ENCODER_CONFIG_FILE),
        )
        .map(|card| card.objective.name())
        .unwrap_or("bpr"),
    };
    PathBuf::from("runs")
        .join(crate::checkpoint::dataset_folder(dataset))
        .join(crate::checkpoint::run_name(&[algo.name(), tag], seed))
}

/// A training batch: uniform samples, their shifts when augmenting, and the heads' features.
pub fn draw_batch(
    store: &FrameStore,
    cfg: &AgentConfig,
    source: &FeatureSource,
    rng: &mut impl rand::Rng,
    device: &Device,
) -> FeatureBatch {
    let ids = store.sample_ids(rng, cfg.batch_size);
    let shifts = cfg.augment.then(|| {
        (
            sample_shifts(rng, cfg.batch_size, cfg.pad),
            sample_shifts(rng, cfg.batch_size, cfg.pad),
        )
    });
    let shifts = shifts.as_ref().map(|(a, b)| (a.as_slice(), b.as_slice()));
    feature_batch(store, &ids, shifts, cfg.pad, source, device)
}

/// Train an agent: set up, loop, finish.
pub fn train(args: TrainArgs) -> Result<TrainSummary> {
    let mut ws = Workspace::new(args)?;
    ws.train()?;
    ws.finish()
}

/// A running `vbpr train`.
pub struct Workspace {
    args: TrainArgs,
    cfg: AgentConfig,
    store: FrameStore,
    task: String,
    distractions: Vec<Distraction>,
    out: PathBuf,
    device: Device,
    device_name: String,
    agent: Agent,
    enc_cfg: EncoderConfig,
    heads: crate::agent::HeadsConfig,
    cache: Option<FeatureCache>,
    gpu: Option<GpuFrameStore>,
    held_ids: Vec<usize>,
    /// The lock, the counters, checkpoints, the bar.
    folder: RunFolder<AgentState>,
    start_update: u64,
    metrics: JsonlWriter,
    window: RateWindow,
    eval_s: f64,
    last_losses: (Option<f64>, Option<f64>),
    last_eval: Vec<ModeReturn>,
    /// Updates past the checkpoint resumed from whose evaluation finished before the run was
    /// stopped: replaying the same updates reproduces the same policy, so they are not run again.
    evaluated: BTreeMap<u64, Vec<EpisodeResult>>,
}

/// Keep eval.jsonl's lines up to update `kept` (the checkpoint resumed from; `None`: a fresh
/// start keeps nothing), and past it the updates whose evaluation is complete (`per_eval`
/// episodes); drop a partial one (the run stopped during it). Returns the complete evaluations
/// past `kept`.
fn trim_evals(
    path: &Path,
    kept: Option<u64>,
    per_eval: usize,
) -> Result<BTreeMap<u64, Vec<EpisodeResult>>> {
    if !path.exists() {
        return Ok(BTreeMap::new());
    }
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("{}: cannot read", path.display()))?;
    let mut out = String::new();
    // Past `kept`: each update's lines as written, and as results.
    let mut later: BTreeMap<u64, (String, Vec<EpisodeResult>)> = BTreeMap::new();
    for line in text.lines() {
        // A line cut by the stop (the last one) does not parse and is dropped.
        let Ok(r) = serde_json::from_str::<EpisodeResult>(line) else {
            continue;
        };
        match r.update {
            Some(u) if kept.is_some_and(|k| u <= k) => {
                out.push_str(line);
                out.push('\n');
            }
            Some(u) if kept.is_some() => {
                let (lines, results) = later.entry(u).or_default();
                lines.push_str(line);
                lines.push('\n');
                results.push(r);
            }
            _ => {}
        }
    }
    later.retain(|_, (_, results)| results.len() == per_eval);
    for (lines, _) in later.values() {
        out.push_str(lines);
    }
    crate::metrics::write_atomic(path, out.as_bytes())?;
    Ok(later.into_iter().map(|(u, (_, r))| (u, r)).collect())
}

impl Workspace {
    /// Data, device, encoder and agent, and — with `--resume` — the last checkpoint.
    pub fn new(args: TrainArgs) -> Result<Self> {
        let cfg = args.config.clone();
        cfg.validate()?;
        let distractions: Vec<Distraction> = cfg.eval_distractions.clone();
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
            frame_stack: cfg.frame_stack,
            nstep: cfg.nstep,
            gamma: cfg.gamma,
        };
        let out = args
            .out
            .clone()
            .unwrap_or_else(|| default_out(&args.dataset, cfg.algo, &args.encoder, cfg.seed));
        // Locked before the (long) load: a second writer is refused at once.
        let mut folder = RunFolder::open(
            &out,
            args.resume,
            "metrics.jsonl",
            "update",
            AgentState::default,
        )?;
        let (store, report) = FrameStore::load(&spec.files, spec.format, options)?;
        eprintln!("{}: {report}", spec.dir.display());

        let compute = select_device(args.device)?;
        let device = compute.device.clone().autodiff();
        device.seed(cfg.seed);
        let (kind, encoder, enc_cfg, layout) = Self::encoder(&args, &cfg, &store, &device)?;
        let heads = kind.heads(&enc_cfg, &cfg, store.action_dim());
        let mut agent = Agent::new(kind, encoder, &heads, &cfg, &device);
        if let Some(dir) = &folder.resume_from {
            agent = agent.load(dir)?;
        }
        let update = folder.state.update;
        folder.config(
            &serde_json::json!({
                "vbpr_version": crate::version(),
                "dataset": &spec,
                "task": &task,
                "device": &compute.description,
                "encoder": args.encoder.to_string(),
                "representation": kind,
                "layout": layout,
                "encoder_config": enc_cfg,
                "heads": heads,
                "transitions": store.len(),
                "agent": &cfg,
            }),
            args.force,
        )?;
        let metrics = JsonlWriter::open(&out.join("metrics.jsonl"), Some(("update", update)))?;
        let evaluated = trim_evals(
            &out.join("eval.jsonl"),
            folder.resume_from.as_ref().map(|_| update),
            cfg.eval_episodes * distractions.len(),
        )?;
        let cache = (kind == ReprKind::Frozen && !cfg.augment && cfg.cache_features)
            .then(|| FeatureCache::build(&store, &agent.encoder, &device, args.quiet));
        let gpu = gpu_frame_store(&store, &device, cfg.gpu_batches && cache.is_none())?;
        let held_ids = store.sample_ids(
            &mut rng_for(cfg.seed, stream::HELD_BATCH, 0),
            cfg.cadence.rank.zeta_batch.max(1),
        );
        folder.show_progress(args.quiet, cfg.steps, "updates");
        folder.start_clock();
        Ok(Workspace {
            start_update: update,
            args,
            cfg,
            store,
            task,
            distractions,
            out,
            device,
            device_name: compute.description,
            agent,
            enc_cfg,
            heads,
            cache,
            gpu,
            held_ids,
            folder,
            metrics,
            window: RateWindow::default(),
            eval_s: 0.0,
            last_losses: (None, None),
            last_eval: Vec::new(),
            evaluated,
        })
    }

    /// The encoder the heads sit on: a pretrained one (checked against the dataset), or a fresh
    /// one trained by the critic.
    fn encoder(
        args: &TrainArgs,
        cfg: &AgentConfig,
        store: &FrameStore,
        device: &Device,
    ) -> Result<(ReprKind, Encoder, EncoderConfig, Option<Layout>)> {
        Ok(match &args.encoder {
            EncoderChoice::Pretrained(dir) if args.cotrain => bail!(
                "{}: --cotrain bpr trains a fresh encoder alongside the agent; use --encoder scratch",
                dir.display()
            ),
            EncoderChoice::Pretrained(dir) => {
                let (encoder, card) = super::pretrain::load_encoder(dir, device)?;
                let enc_cfg = card.config;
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
                let kind = match (card.layout, args.freeze_all) {
                    (Layout::Release, Some(true)) => bail!(
                        "{}: pretrained in the release layout (the predictor read the conv \
                         features), so its 256-d head is untrained: use --freeze conv",
                        dir.display()
                    ),
                    (Layout::Release, _) | (Layout::Paper, Some(false)) => ReprKind::FrozenConv,
                    (Layout::Paper, _) => ReprKind::Frozen,
                };
                (kind, encoder, enc_cfg, Some(card.layout))
            }
            EncoderChoice::Random if args.cotrain => bail!(
                "--cotrain bpr trains its encoder; --encoder random is never trained: use --encoder scratch"
            ),
            EncoderChoice::Scratch | EncoderChoice::Random => {
                let enc_cfg = EncoderConfig {
                    image_size: store.image_size(),
                    in_channels: store.obs_channels(),
                    conv_channels: cfg.conv_channels,
                    feature_dim: cfg.feature_dim,
                };
                let mut rng = rng_for(cfg.seed, stream::INIT, 0);
                let encoder = Encoder::new(&enc_cfg, &mut rng, device);
                let kind = match (&args.encoder, args.cotrain) {
                    (EncoderChoice::Random, _) => ReprKind::Frozen,
                    (_, true) => ReprKind::Cotrain,
                    _ => ReprKind::Scratch,
                };
                let layout = (args.cotrain || kind == ReprKind::Frozen).then_some(Layout::Paper);
                (kind, encoder, enc_cfg, layout)
            }
        })
    }

    pub fn source(&self) -> FeatureSource<'_> {
        FeatureSource {
            encoder: &self.agent.encoder,
            kind: self.agent.kind,
            cache: self.cache.as_ref(),
            next: self.cfg.algo != Algo::Bc,
            gpu: self.gpu.as_ref(),
        }
    }

    /// The batch of update `u`, drawn from the update's generator (which `agent.update` then
    /// continues for its action noise).
    fn batch(&self, rng: &mut impl rand::Rng) -> FeatureBatch {
        draw_batch(&self.store, &self.cfg, &self.source(), rng, &self.device)
    }

    /// The loop: one update per step, then whatever is due.
    pub fn train(&mut self) -> Result<()> {
        if self.folder.state.update == 0 && self.cfg.eval_at_start {
            self.evaluate()?;
        }
        while self.folder.state.update < self.cfg.steps {
            let mut rng = rng_for(self.cfg.seed, stream::TRAIN_STEP, self.folder.state.update);
            let batch = self.batch(&mut rng);
            let stats = self
                .agent
                .update(&batch, self.folder.state.update, &mut rng);
            self.folder.state.update += 1;
            self.window.tick();
            let (u, last) = (self.folder.state.update, self.cfg.steps);
            if due(u, self.cfg.cadence.log_every, last) {
                self.log(&stats, due(u, self.cfg.cadence.zeta_every, last))?;
            }
            if due(u, self.cfg.eval_every, last) {
                match self.evaluated.remove(&u) {
                    Some(done) => self.last_eval = self.summarise(&done),
                    None => self.evaluate()?,
                }
            }
            if due(u, self.cfg.cadence.checkpoint_every, last) {
                self.snapshot()?;
            }
            if let Some(b) = &self.folder.bar {
                b.set_position(u);
            }
            // Every update reads its own generator and logs only its own values, so a
            // checkpoint here resumes exactly.
            let agent = &mut self.agent;
            self.folder.boundary(|tmp| agent.save(tmp))?;
        }
        Ok(())
    }

    /// A metrics line (reading the losses back from the device), ζ when asked for.
    fn log(&mut self, stats: &crate::agent::UpdateStats, with_zeta: bool) -> Result<()> {
        let u = self.folder.state.update;
        let actor_loss = stats.actor_loss.clone().into_scalar::<f32>() as f64;
        let critic_loss = scalar(&stats.critic_loss);
        if !actor_loss.is_finite() || critic_loss.is_some_and(|c| !c.is_finite()) {
            bail!(
                "{}: losses became non-finite at update {u} (actor {actor_loss}, critic {critic_loss:?})",
                self.out.display()
            );
        }
        let rank = with_zeta.then(|| self.rank());
        self.metrics.write(&Metrics {
            update: u,
            critic_loss,
            actor_loss,
            q_mean: scalar(&stats.q_mean),
            lambda: scalar(&stats.lambda),
            sigma: stats.sigma,
            updates_per_s: self.window.take_rate(),
            elapsed_s: self.folder.started.elapsed().as_secs_f64() - self.eval_s,
            rank,
            bpr_loss: scalar(&stats.bpr_loss),
        })?;
        self.last_losses = (Some(actor_loss), critic_loss);
        if let Some(b) = &self.folder.bar {
            b.set_message(format!(
                "{} actor {actor_loss:.3}{}",
                self.cfg.algo.name(),
                critic_loss.map_or(String::new(), |c| format!(" critic {c:.3}"))
            ));
        }
        Ok(())
    }

    /// ζ and srank of the representation the value (or, for BC, the policy) is built on: the
    /// critic's penultimate features Ψ of the held batch's state-action pairs.
    ///
    /// The held batch (`zeta_batch`, ≥ the layer's width so that ζ is not capped by the rows)
    /// is encoded in chunks of 256 samples: 4096 pixel observations at once would take ~4 GB
    /// of conv activations.
    fn rank(&self) -> Rank {
        const CHUNK: usize = 256;
        let mut values = Vec::new();
        let mut cols = 0;
        for ids in self.held_ids.chunks(CHUNK) {
            let held = feature_batch(
                &self.store,
                ids,
                None,
                self.cfg.pad,
                &self.source(),
                &self.device,
            );
            let z = self
                .agent
                .penultimate(held.features.detach(), held.action)
                .detach();
            cols = z.dims()[1];
            values.extend(tensors::to_vec(z));
        }
        let rows = self.held_ids.len();
        rank(&values, rows, cols, &self.cfg.cadence.rank)
    }

    fn policy_card(&self) -> PolicyCard {
        PolicyCard {
            algo: self.cfg.algo,
            kind: self.agent.kind,
            encoder: self.enc_cfg,
            heads: self.heads,
            task: self.task.clone(),
            update: self.folder.state.update,
        }
    }

    /// Mean ± std of the return per distraction.
    fn summarise(&self, results: &[EpisodeResult]) -> Vec<ModeReturn> {
        self.distractions
            .iter()
            .map(|d| {
                let r: Vec<f64> = results
                    .iter()
                    .filter(|r| r.distraction == d.label())
                    .map(|r| r.episode_return)
                    .collect();
                let (mean, std) = crate::stats::mean_std(&r);
                ModeReturn {
                    distraction: d.label(),
                    mean,
                    std,
                }
            })
            .collect()
    }

    /// Save the current policy and evaluate it in dm_control under every eval mode.
    fn evaluate(&mut self) -> Result<()> {
        let cfg = &self.cfg;
        if cfg.eval_every == 0 || cfg.eval_episodes == 0 {
            return Ok(());
        }
        let t = Instant::now();
        let u = self.folder.state.update;
        save_policy(
            &self.out,
            &self.policy_card(),
            &self.agent.encoder,
            &self.agent.actor,
        )?;
        let eval = EvalArgs {
            episodes: cfg.eval_episodes,
            distractions: self.distractions.clone(),
            seed: cfg.seed,
            workers: self.args.eval_workers,
            max_steps: cfg.eval_max_steps,
            backgrounds: self.args.backgrounds.clone(),
            quiet: true,
            update: Some(u),
            ..EvalArgs::new(
                &self.task,
                PolicySpec::Run(self.out.clone()),
                self.out.join("eval.jsonl"),
            )
        };
        let results = run_eval(&eval);
        self.eval_s += t.elapsed().as_secs_f64();
        let results = results?;
        self.last_eval = self.summarise(&results);
        let line: Vec<String> = self
            .last_eval
            .iter()
            .map(|e| format!("{} {:.1} ± {:.1}", e.distraction, e.mean, e.std))
            .collect();
        let msg = format!("eval at update {u}: {}", line.join(", "));
        match &self.folder.bar {
            // A hidden bar (no terminal) would swallow the line.
            Some(b) if !b.is_hidden() => b.println(msg),
            _ => eprintln!("{msg}"),
        }
        Ok(())
    }

    /// An atomic checkpoint: heads, target, optimizers (and a trained encoder), and the step.
    fn snapshot(&mut self) -> Result<()> {
        let agent = &mut self.agent;
        self.folder.checkpoint(|tmp| agent.save(tmp))
    }

    /// The final policy (for `vbpr eval --policy RUN_DIR`, even without evaluation) and the
    /// summary.
    pub fn finish(self) -> Result<TrainSummary> {
        save_policy(
            &self.out,
            &self.policy_card(),
            &self.agent.encoder,
            &self.agent.actor,
        )?;
        let train_s = self.folder.started.elapsed().as_secs_f64() - self.eval_s;
        let summary = TrainSummary {
            out_dir: self.out.clone(),
            updates: self.folder.state.update,
            final_actor_loss: self.last_losses.0,
            final_critic_loss: self.last_losses.1,
            last_eval: self.last_eval,
            updates_per_s: (self.folder.state.update - self.start_update) as f64
                / train_s.max(1e-9),
            device: self.device_name,
            train_s,
            eval_s: self.eval_s,
        };
        self.folder.finish(&summary)?;
        Ok(summary)
    }
}
