//! The BPR paper's D4RL half: `vbpr pretrain --obs state` (BPR on state) and `vbpr train --obs
//! state --algo td3bc|cql|edac` (on raw normalised state or a frozen BPR encoder's features),
//! evaluated in Gymnasium MuJoCo with D4RL normalised scores.
//!
//! As the authors' `main.py` does: states normalised by the dataset's mean and std (+ 1e-3);
//! every `eval_every` updates, 10 episodes of the deterministic policy in the environment, the
//! same environment seeds at every evaluation; the frozen encoder's features of every dataset
//! state computed once, before the first update (the authors recompute them on every batch).
//! Every draw comes from `(seed, stream, update)`, and a checkpoint is written at each log or
//! evaluation point, so a resumed run equals an uninterrupted one.

use crate::agent::cql_state::{Cql, CqlNoise, CqlSettings};
use crate::agent::edac_state::{Edac, EdacNoise, EdacSettings};
use crate::agent::td3bc_state::{StateBatch, Td3bc, Td3bcSettings};
use crate::behaviour::mlp::{dense_layer, DenseLayer, MlpPolicyFile};
use crate::checkpoint;
use crate::data::state::{load_state_dataset, normalized_score, StateDataset};
use crate::data::tensors::matrix;
use crate::device::{select_device, DeviceChoice};
use crate::metrics::JsonlWriter;
use crate::model::heads::normal_noise;
use crate::model::state_encoder::{
    load_state_encoder, normalize_states, save_state_encoder, StateEncoderArch, StateEncoderCard,
};
use crate::objective::bpr_state::{state_adam, BprState, BprStateNets};
use crate::objective::state_source::{batch_rows, gather, StateSource};
use crate::objective::{Objective, StateShape};
use crate::rng::{rng_for, stream};
use anyhow::{bail, Context, Result};
use burn::tensor::{Device, Tensor};
use rand::Rng;
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// One line of a state agent's `eval.jsonl` (read back by `report::state`).
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct StateEvalLine {
    pub step: u64,
    pub env: String,
    pub returns: Vec<f64>,
    /// Each episode's steps (a return of −4 over 12 steps: the agent fell at once). Lines
    /// written before it have none.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub lengths: Vec<u64>,
    pub return_mean: f64,
    /// D4RL's normalised score of each episode's return, and their mean.
    pub normalized_scores: Vec<f64>,
    pub normalized_score: f64,
    pub wall_s: f64,
}

/// `vbpr pretrain --obs state` settings (defaults: `configs/pretrain-state.json`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
// No `deny_unknown_fields` (serde refuses it beside `flatten`): `config::load` refuses a key
// the shipped config lacks, and a test holds the shipped keys to the struct's.
pub struct StatePretrainConfig {
    pub steps: u64,
    pub batch_size: usize,
    pub lr: f64,
    pub hidden_dim: usize,
    pub feature_dim: usize,
    /// Which of the authors' encoders (and predictors) to train.
    pub architecture: StateEncoderArch,
    /// Normalise states by the dataset's mean and std (TD3+BC's code); CQL's and EDAC's read raw
    /// states (the card then holds mean 0 and std 1).
    pub normalize_states: bool,
    /// The backbone the authors pair this encoder with (`vbpr pretrain --for`).
    pub paired_with: StateAlgo,
    /// Mean loss logged, and a checkpoint written, every this many updates.
    pub log_every: u64,
    /// ζ and srank of the encoder's features on a held batch of dataset states, at every log
    /// line (the paper's effective dimension, measured as on pixels; top-level keys in the JSON).
    #[serde(flatten)]
    pub rank: crate::config::RankSettings,
    pub seed: u64,
    /// Where each default comes from.
    pub sources: BTreeMap<String, String>,
}

/// `vbpr train --obs state` settings (defaults: `configs/agent-state.json`): the loop's and
/// each backbone's.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StateAgentConfig {
    pub steps: u64,
    pub batch_size: usize,
    pub eval_every: u64,
    pub eval_episodes: usize,
    /// Per backbone, whether raw-state runs normalise states by the dataset's mean and std (the
    /// authors': TD3+BC yes, CQL and EDAC no; a BPR encoder's run reads states as it was
    /// pretrained).
    pub normalize_states: PerBackbone<bool>,
    /// Mean losses logged every this many updates.
    pub log_every: u64,
    pub seed: u64,
    pub cql: CqlSettings,
    pub edac: EdacSettings,
    /// EDAC's N and η per D4RL task (`halfcheetah-medium-expert`), laid onto `edac` for a run
    /// on that task before a `--config` file (which wins).
    pub edac_by_dataset: BTreeMap<String, EdacEnsemble>,
    pub td3bc: Td3bcSettings,
    pub sources: BTreeMap<String, String>,
}

/// EDAC's two per-dataset settings.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EdacEnsemble {
    pub num_critics: usize,
    pub eta: f64,
}

/// One value per state backbone (a setting whose authors' choice differs between them).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PerBackbone<T> {
    pub td3bc: T,
    pub cql: T,
    pub edac: T,
}

impl<T: Copy> PerBackbone<T> {
    pub fn get(&self, algo: StateAlgo) -> T {
        match algo {
            StateAlgo::Td3bc => self.td3bc,
            StateAlgo::Cql => self.cql,
            StateAlgo::Edac => self.edac,
        }
    }
}

/// The offline backbones on state.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum StateAlgo {
    Td3bc,
    Cql,
    Edac,
}

impl StateAlgo {
    pub fn name(self) -> &'static str {
        match self {
            Self::Td3bc => "td3bc",
            Self::Cql => "cql",
            Self::Edac => "edac",
        }
    }

    pub const ALL: [StateAlgo; 3] = [Self::Td3bc, Self::Cql, Self::Edac];
}

/// One state agent of either backbone (one lives per run; the size difference does not matter).
#[allow(clippy::large_enum_variant)]
enum StateAgent {
    Td3bc(Td3bc),
    Cql(Cql),
    Edac(Edac),
}

/// The scalars of one update.
struct StepValues {
    critic_loss: f64,
    actor_loss: Option<f64>,
    /// TD3+BC's actor updates: mean Q1(s, π(s)), its max, and the BC error.
    actor_terms: Option<[f64; 3]>,
    cql: Option<f64>,
    diversity: Option<f64>,
}

impl StateAgent {
    fn new(
        algo: StateAlgo,
        input_dim: usize,
        a: usize,
        cfg: &StateAgentConfig,
        device: &Device,
    ) -> Self {
        let mut rng = rng_for(cfg.seed, stream::INIT, 0);
        match algo {
            StateAlgo::Td3bc => Self::Td3bc(Td3bc::new(input_dim, a, cfg.td3bc, &mut rng, device)),
            StateAlgo::Cql => Self::Cql(Cql::new(input_dim, a, cfg.cql, &mut rng, device)),
            StateAlgo::Edac => Self::Edac(Edac::new(input_dim, a, cfg.edac, &mut rng, device)),
        }
    }

    /// One update on `batch`, its noise drawn from `rng` after the batch.
    fn step(&mut self, batch: &StateBatch, rng: &mut impl Rng, device: &Device) -> StepValues {
        let [b, a] = batch.action.dims();
        let value = |t: Tensor<1>| t.into_scalar::<f32>() as f64;
        match self {
            Self::Td3bc(agent) => {
                let stats = agent.update(batch, normal_noise(rng, b, a, device));
                StepValues {
                    critic_loss: value(stats.critic_loss),
                    actor_loss: stats.actor_loss.map(value),
                    actor_terms: stats
                        .actor_terms
                        .map(|t| [value(t.q_mean), value(t.q_max), value(t.bc)]),
                    cql: None,
                    diversity: None,
                }
            }
            Self::Cql(agent) => {
                let noise = CqlNoise::draw(rng, b, a, agent.settings.num_random, device);
                let stats = agent.update(batch, noise);
                StepValues {
                    critic_loss: value(stats.critic_loss),
                    actor_loss: Some(value(stats.policy_loss)),
                    actor_terms: None,
                    cql: Some(value(stats.cql)),
                    diversity: None,
                }
            }
            Self::Edac(agent) => {
                let stats = agent.update(batch, EdacNoise::draw(rng, b, a, device));
                StepValues {
                    critic_loss: value(stats.critic_loss),
                    actor_loss: Some(value(stats.policy_loss)),
                    actor_terms: None,
                    cql: None,
                    diversity: stats.diversity.map(value),
                }
            }
        }
    }

    /// The deterministic policy's layers (TD3+BC's actor; CQL's and EDAC's tanh of the
    /// Gaussian's mean, the first |A| outputs).
    fn policy_layers(&self) -> Vec<DenseLayer> {
        match self {
            Self::Td3bc(agent) => agent.actor.policy.layers.iter().map(dense_layer).collect(),
            Self::Cql(agent) => agent.policy.net.layers.iter().map(dense_layer).collect(),
            Self::Edac(agent) => agent.policy.net.layers.iter().map(dense_layer).collect(),
        }
    }

    fn save(&self, dir: &Path) -> Result<()> {
        match self {
            Self::Td3bc(agent) => agent.save(dir),
            Self::Cql(agent) => agent.save(dir),
            Self::Edac(agent) => agent.save(dir),
        }
    }

    fn load(self, dir: &Path, updates: u64) -> Result<Self> {
        Ok(match self {
            Self::Td3bc(agent) => {
                let mut agent = agent.load(dir)?;
                agent.updates = updates;
                Self::Td3bc(agent)
            }
            Self::Cql(agent) => {
                let mut agent = agent.load(dir)?;
                agent.updates = updates;
                Self::Cql(agent)
            }
            Self::Edac(agent) => {
                let mut agent = agent.load(dir)?;
                agent.updates = updates;
                Self::Edac(agent)
            }
        })
    }
}

impl StatePretrainConfig {
    /// TD3+BC's pairing (`configs/pretrain-state.json`), overridden by `file`.
    pub fn load(file: Option<&Path>) -> Result<Self> {
        Self::load_for(StateAlgo::Td3bc, file)
    }

    /// The encoder the authors pair with `backbone` (`configs/pretrain-state[-cql|-edac].json`),
    /// overridden by `file`.
    pub fn load_for(backbone: StateAlgo, file: Option<&Path>) -> Result<Self> {
        let name = match backbone {
            StateAlgo::Td3bc => "pretrain-state",
            StateAlgo::Cql => "pretrain-state-cql",
            StateAlgo::Edac => "pretrain-state-edac",
        };
        crate::config::load(name, file)
    }
}

impl StateAgentConfig {
    /// The shipped defaults overridden by `file`, for no dataset in particular.
    pub fn load(file: Option<&Path>) -> Result<Self> {
        crate::config::load("agent-state", file)
    }

    /// The settings of a run on `dataset`: the shipped defaults, that task's `edac_by_dataset`
    /// row laid onto `edac`, then `file`.
    pub fn load_for(dataset: &str, file: Option<&Path>) -> Result<Self> {
        let mut value = crate::config::shipped_value("agent-state")?;
        if let Some(task) = d4rl_task(dataset) {
            if let Some(row) = value["edac_by_dataset"].get(&task).cloned() {
                for key in ["num_critics", "eta"] {
                    value["edac"][key] = row[key].clone();
                }
            }
        }
        crate::config::load_over("agent-state", value, file)
    }
}

/// The D4RL task a dataset's name is of, `<env>-<level>` (`hopper-medium-expert`), whatever its
/// spelling: D4RL's `hopper-medium-expert-v2` or file name `hopper_medium_expert-v2.hdf5`, a
/// Minari id `mujoco/hopper/medium-v0`, a path to one.
pub fn d4rl_task(dataset: &str) -> Option<String> {
    let name = dataset.to_ascii_lowercase().replace(['_', '/', '.'], "-");
    let env = ["halfcheetah", "hopper", "walker2d"]
        .into_iter()
        .find(|e| name.contains(e))?;
    let rest = &name[name.find(env)? + env.len()..];
    // Longest first: `medium-expert` before `medium`.
    let level = [
        "medium-expert",
        "medium-replay",
        "full-replay",
        "medium",
        "expert",
        "random",
    ]
    .into_iter()
    .find(|l| rest.contains(l))?;
    Some(format!("{env}-{level}"))
}

/// What a state agent's networks read.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum StateEncoderChoice {
    /// The (normalised) state itself.
    Raw,
    /// A `vbpr pretrain --obs state` run, frozen.
    Run(PathBuf),
    /// A fresh state encoder trained by BPR in the same update as the agent, which reads its
    /// features detached (the paper's appendix "TD3+BC Co-training with BPR"; `--cotrain bpr`).
    Cotrain,
}

impl StateEncoderChoice {
    /// `--encoder` as `vbpr train` parses it: `raw` (or `scratch`) or a pretraining run.
    pub fn from_choice(c: &super::EncoderChoice) -> Result<Self> {
        Ok(match c {
            super::EncoderChoice::Scratch => Self::Raw,
            super::EncoderChoice::Pretrained(p) if p.as_os_str() == "raw" => Self::Raw,
            super::EncoderChoice::Pretrained(p) => Self::Run(p.clone()),
            super::EncoderChoice::Random => {
                bail!("--encoder random is for pixels; on state use raw or a pretraining run")
            }
        })
    }
}

impl std::fmt::Display for StateEncoderChoice {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::Raw => f.write_str("raw"),
            Self::Run(p) => write!(f, "{}", p.display()),
            Self::Cotrain => f.write_str("cotrain:bpr"),
        }
    }
}

#[derive(Clone, Debug)]
pub struct StateRunArgs {
    pub dataset: String,
    pub data_dir: Option<PathBuf>,
    pub device: DeviceChoice,
    pub out: PathBuf,
    pub resume: bool,
    pub force: bool,
    pub quiet: bool,
    /// Parallel evaluation episodes (agents only).
    pub workers: usize,
}

/// A state run's default folder: `runs/state/<dataset>/<what>-<seed>`.
pub fn default_out(dataset: &str, what: &[&str], seed: u64) -> PathBuf {
    PathBuf::from("runs")
        .join("state")
        .join(checkpoint::dataset_folder(dataset))
        .join(checkpoint::run_name(what, seed))
}

fn load_dataset(args: &StateRunArgs) -> Result<StateDataset> {
    let ds = load_state_dataset(&args.dataset, args.data_dir.as_deref())?;
    if ds.is_empty() {
        bail!("{}: the dataset has no transitions", ds.path.display());
    }
    Ok(ds)
}

/// Counters a run checkpoints.
#[derive(Clone, Debug, Default, Serialize, Deserialize)]
struct RunState {
    update: u64,
    wall_s: f64,
    /// The sums since the last metrics line: nonzero only in a checkpoint written at a stop
    /// between two lines (periodic checkpoints follow a line).
    #[serde(default)]
    interval: IntervalSums,
}

/// Sums over the updates since the last metrics line (the line writes their means), kept bit
/// for bit by a checkpoint so that a run stopped between two lines writes the same line after
/// its resume.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
struct IntervalSums {
    updates: u64,
    /// Updates that stepped the actor (TD3+BC's is delayed).
    actor_updates: u64,
    /// The critic loss (on state pretraining: the objective's loss).
    #[serde(with = "crate::schedule::exact_f64")]
    critic: f64,
    #[serde(with = "crate::schedule::exact_f64")]
    actor: f64,
    #[serde(with = "crate::schedule::exact_f64")]
    cql: f64,
    #[serde(with = "crate::schedule::exact_f64")]
    diversity: f64,
    #[serde(with = "crate::schedule::exact_f64")]
    bpr: f64,
    /// TD3+BC's actor terms, over its actor updates: the sums of mean Q and of the BC error,
    /// and the largest Q (meaningful once `actor_updates` > 0).
    #[serde(default, with = "crate::schedule::exact_f64")]
    q_mean: f64,
    #[serde(default, with = "crate::schedule::exact_f64")]
    q_max: f64,
    #[serde(default, with = "crate::schedule::exact_f64")]
    bc: f64,
}

/// One run folder: lock, config, logs, checkpoint, progress.
struct RunFolder {
    out: PathBuf,
    resume_from: Option<PathBuf>,
    state: RunState,
    bar: Option<indicatif::ProgressBar>,
    started: Instant,
    _dir: checkpoint::RunDir,
}

impl RunFolder {
    fn open(args: &StateRunArgs, log: &str, total: u64) -> Result<Self> {
        let dir = checkpoint::prepare_run_dir(&args.out, args.resume, log)?;
        let resume_from = dir.resume_from.clone();
        let state: RunState = match &resume_from {
            Some(c) => crate::config::load_json(&c.join(checkpoint::STATE_FILE))?,
            None => RunState::default(),
        };
        if resume_from.is_some() {
            eprintln!(
                "{}: resuming at update {}",
                args.out.display(),
                state.update
            );
        }
        let bar = (!args.quiet).then(|| crate::progress::bar(total, "updates"));
        if let Some(b) = &bar {
            b.set_position(state.update);
        }
        Ok(RunFolder {
            out: args.out.clone(),
            resume_from,
            state,
            bar,
            started: Instant::now(),
            _dir: dir,
        })
    }

    fn config(&self, config: &serde_json::Value, force: bool) -> Result<()> {
        checkpoint::write_run_config(
            &self.out,
            self.resume_from.as_deref(),
            self.state.update,
            config,
            force,
        )
    }

    fn wall_s(&self, wall0: f64) -> f64 {
        wall0 + self.started.elapsed().as_secs_f64()
    }

    fn checkpoint(&self, fill: impl FnOnce(&Path) -> Result<()>) -> Result<()> {
        checkpoint::save(&self.out, |tmp| {
            fill(tmp)?;
            crate::config::write_json(&tmp.join(checkpoint::STATE_FILE), &self.state)
        })
    }

    /// At an update boundary: if a signal asked to stop, the checkpoint (with the interval's
    /// sums so far and the wall time), then [`crate::interrupt::Interrupted`].
    fn stop_if_asked(&mut self, wall0: f64, fill: impl FnOnce(&Path) -> Result<()>) -> Result<()> {
        if crate::interrupt::requested().is_none() {
            return Ok(());
        }
        self.state.wall_s = self.wall_s(wall0);
        let at = self.state.update;
        crate::interrupt::stop_here(
            &self.out,
            || format!("update {at}"),
            || self.checkpoint(fill),
        )
    }
}

/// What `vbpr pretrain --obs state` reports.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct StatePretrainSummary {
    pub steps: u64,
    pub first_loss: Option<f64>,
    pub final_loss: Option<f64>,
    pub updates_per_s: f64,
    pub device: String,
    pub out_dir: PathBuf,
}

/// One line of a state pretraining's `metrics.jsonl`.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct StatePretrainLine {
    pub step: u64,
    pub loss: f64,
    /// The paper's ζ and Kumar et al.'s srank of the features on the held batch.
    pub zeta: usize,
    pub srank: usize,
    pub wall_s: f64,
}

/// Pretrain the state encoder with `objective` (BPR, the inverse model or HOMER: `Objective::ON_STATE`).
pub fn pretrain_state(
    args: &StateRunArgs,
    objective: Objective,
    cfg: &StatePretrainConfig,
) -> Result<StatePretrainSummary> {
    if cfg.batch_size == 0 || cfg.log_every == 0 {
        bail!("state pretraining needs batch_size and log_every >= 1");
    }
    let mut folder = RunFolder::open(args, "metrics.jsonl", cfg.steps)?;
    let ds = load_dataset(args)?;
    let compute = select_device(args.device)?;
    let device: Device = compute.device.clone().autodiff();
    device.seed(cfg.seed);
    let (mean, std) = if cfg.normalize_states {
        ds.normalizer()
    } else {
        (vec![0.0; ds.obs_dim], vec![1.0; ds.obs_dim])
    };
    let mut states = ds.observations.clone();
    normalize_states(&mut states, &mean, &std);
    let (d, a) = (ds.obs_dim, ds.action_dim);
    let shape = StateShape {
        obs_dim: d,
        action_dim: a,
        hidden: cfg.hidden_dim,
        feature_dim: cfg.feature_dim,
        arch: cfg.architecture,
    };
    let mut model = objective.build_state(
        shape,
        cfg.lr,
        &mut rng_for(cfg.seed, stream::INIT, 0),
        &device,
    )?;
    let mut optim = state_adam();
    // The optimizer's checkpoint name is the objective's networks' (`bpr_state`, …).
    let optim_name = format!("{}_state", objective.name());
    if let Some(dir) = &folder.resume_from {
        model.load(dir)?;
        optim = checkpoint::load_optim(optim, dir, &optim_name)?;
    }
    folder.config(
        &serde_json::json!({ "obs": "state", "objective": objective.name(), "dataset": args.dataset,
            "dataset_path": ds.path, "pretrain": cfg, "device": compute.description,
            "vbpr_version": crate::version() }),
        args.force,
    )?;
    let mut log = JsonlWriter::open(
        &args.out.join("metrics.jsonl"),
        folder
            .resume_from
            .as_ref()
            .map(|_| ("step", folder.state.update)),
    )?;
    let wall0 = folder.state.wall_s;
    let start = folder.state.update;
    let t0 = Instant::now();
    let mut first_loss = None;
    let mut final_loss = None;
    // The held batch ζ is measured on: fixed rows, from their own generator.
    let held_rows = batch_rows(
        ds.len(),
        cfg.rank.zeta_batch.max(1),
        &mut rng_for(cfg.seed, stream::HELD_BATCH, 0),
    );
    let held = gather(&states, d, &held_rows);
    let mut next_states = ds.next_observations.clone();
    normalize_states(&mut next_states, &mean, &std);
    let source = StateSource {
        states: &states,
        next_states: &next_states,
        actions: &ds.actions,
        obs_dim: d,
        action_dim: a,
        batch_size: cfg.batch_size,
        device: &device,
    };
    while folder.state.update < cfg.steps {
        let u = folder.state.update;
        let mut rng = rng_for(cfg.seed, stream::TRAIN_STEP, u);
        let loss = model
            .update(&source, &mut rng, &mut optim)
            .into_scalar::<f32>() as f64;
        if !loss.is_finite() {
            bail!(
                "{} on state: the loss is not finite at update {u}",
                objective.name()
            );
        }
        first_loss.get_or_insert(loss);
        folder.state.interval.critic += loss;
        folder.state.interval.updates += 1;
        folder.state.update += 1;
        if folder.state.update.is_multiple_of(cfg.log_every) || folder.state.update == cfg.steps {
            let features = model.encoder().features(&held, held_rows.len(), &device);
            let r = crate::objective::rank(&features, held_rows.len(), cfg.feature_dim, &cfg.rank);
            folder.state.wall_s = folder.wall_s(wall0);
            let line = StatePretrainLine {
                step: folder.state.update,
                loss: folder.state.interval.critic / folder.state.interval.updates as f64,
                zeta: r.zeta,
                srank: r.srank,
                wall_s: folder.state.wall_s,
            };
            final_loss = Some(line.loss);
            log.write(&line)?;
            folder.state.interval = IntervalSums::default();
            folder.checkpoint(|tmp| {
                model.save(tmp)?;
                checkpoint::save_optim(&optim, tmp, &optim_name)
            })?;
        }
        if let Some(bar) = &folder.bar {
            bar.set_position(folder.state.update);
        }
        folder.stop_if_asked(wall0, |tmp| {
            model.save(tmp)?;
            checkpoint::save_optim(&optim, tmp, &optim_name)
        })?;
    }
    let card = StateEncoderCard {
        obs_dim: d,
        architecture: cfg.architecture,
        paired_with: cfg.paired_with.name().into(),
        hidden_dim: cfg.hidden_dim,
        feature_dim: cfg.feature_dim,
        objective: objective.name().into(),
        dataset: args.dataset.clone(),
        steps: cfg.steps,
        seed: cfg.seed,
        state_mean: mean,
        state_std: std,
        vbpr_version: crate::version().to_string(),
    };
    save_state_encoder(model.encoder(), &card, &args.out)?;
    if let Some(bar) = &folder.bar {
        bar.finish();
    }
    let done = folder.state.update - start;
    let summary = StatePretrainSummary {
        steps: cfg.steps,
        first_loss,
        final_loss,
        updates_per_s: done as f64 / t0.elapsed().as_secs_f64().max(1e-9),
        device: compute.description,
        out_dir: args.out.clone(),
    };
    // Written last: a run with a summary is finished (what `vbpr sweep` skips).
    crate::config::write_json(&args.out.join("summary.json"), &summary)?;
    Ok(summary)
}

/// One line of a state agent's `metrics.jsonl`: means over the updates since the last line.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct StateAgentLine {
    pub step: u64,
    pub critic_loss: f64,
    pub actor_loss: Option<f64>,
    /// CQL's regulariser (mean of the two Qs'), before α'.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub cql: Option<f64>,
    /// EDAC's ensemble-gradient diversity term, before η.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub q_diversity: Option<f64>,
    /// Co-training: the encoder's BPR loss.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub bpr_loss: Option<f64>,
    /// TD3+BC, over the line's actor updates: the mean of Q1(s, π(s)) (the scale λ = α/mean|Q|
    /// divides by), its largest value, and the behaviour-cloning error mse(π(s), a).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub q_mean: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub q_max: Option<f64>,
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub bc: Option<f64>,
    pub wall_s: f64,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct StateTrainSummary {
    pub updates: u64,
    pub updates_per_s: f64,
    pub last_eval: Option<StateEvalLine>,
    pub device: String,
    pub out_dir: PathBuf,
}

/// The policy a state agent evaluates with: normaliser, then the encoder's and the actor's
/// layers (ReLU between every two, tanh on the output).
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct StatePolicyFile {
    pub state_mean: Vec<f32>,
    pub state_std: Vec<f32>,
    pub mlp: MlpPolicyFile,
}

impl StatePolicyFile {
    pub fn act(&self, state: &[f32]) -> Vec<f32> {
        let mut x = state.to_vec();
        normalize_states(&mut x, &self.state_mean, &self.state_std);
        self.mlp.act(&x)
    }
}

/// The evaluated policy's layers: the encoder's, then the actor's. The rlkit encoder ends in a
/// linear layer, which is folded into the actor's first (the file puts a ReLU between every two
/// layers; TD3+BC's encoder ends in that ReLU).
fn chain_layers(
    mut encoder: Vec<DenseLayer>,
    arch: StateEncoderArch,
    actor: Vec<DenseLayer>,
) -> Vec<DenseLayer> {
    let mut actor = actor.into_iter();
    if arch == StateEncoderArch::Rlkit {
        if let (Some(last), Some(first)) = (encoder.pop(), actor.next()) {
            encoder.push(last.then(&first));
        }
    }
    encoder.extend(actor);
    encoder
}

/// A state agent's checkpoint files: its networks and optimisers, and a co-trained encoder's.
fn save_agent(
    agent: &StateAgent,
    cotrain: Option<&(BprState, burn::optim::ModuleOptimizer)>,
    tmp: &Path,
) -> Result<()> {
    agent.save(tmp)?;
    if let Some((bpr, optim)) = cotrain {
        checkpoint::save_module(&bpr.nets, tmp, "bpr_state")?;
        checkpoint::save_optim(optim, tmp, "bpr_state")?;
    }
    Ok(())
}

/// Train a state backbone on a state dataset, raw or on a frozen state encoder.
pub fn train_state(
    args: &StateRunArgs,
    algo: StateAlgo,
    cfg: &StateAgentConfig,
    encoder: &StateEncoderChoice,
) -> Result<StateTrainSummary> {
    if cfg.batch_size == 0 || cfg.log_every == 0 || cfg.eval_every == 0 {
        bail!("state training needs batch_size, log_every and eval_every >= 1");
    }
    let mut folder = RunFolder::open(args, "eval.jsonl", cfg.steps)?;
    let ds = load_dataset(args)?;
    let env = crate::env::gymnasium_env_for(&ds.env)
        .or_else(|| crate::env::gymnasium_env_for(&args.dataset))
        .with_context(|| {
            format!(
                "{}: no Gymnasium environment for '{}' (one of {})",
                ds.path.display(),
                ds.env,
                crate::env::GYMNASIUM_ENVS.join(", ")
            )
        })?;
    // Checked before training, not at the first evaluation an hour later.
    if let Some((obs, act)) = crate::env::gymnasium_dims(env) {
        if (ds.obs_dim, ds.action_dim) != (obs, act) {
            bail!(
                "{}: {}-d states and {}-d actions, but {env} (where the agent is evaluated) has \
                 {obs}-d observations and {act}-d actions",
                ds.path.display(),
                ds.obs_dim,
                ds.action_dim
            );
        }
    }
    let reference = ds
        .reference
        .or_else(|| crate::data::state::d4rl_reference(env))
        .expect("every Gymnasium env vbpr hosts has D4RL reference returns");
    let compute = select_device(args.device)?;
    let device: Device = compute.device.clone().autodiff();
    device.seed(cfg.seed);
    let (d, a) = (ds.obs_dim, ds.action_dim);

    // Inputs: normalised states, or the frozen encoder's features of them (computed once).
    let (mut states, mut next_states) = (ds.observations.clone(), ds.next_observations.clone());
    // Co-training: BPR's networks and settings as `vbpr pretrain --obs state` makes them, from
    // their own generator (the agent's initialisation is the same as without).
    let pretrain_cfg = StatePretrainConfig::load(None)?;
    let mut cotrain = (*encoder == StateEncoderChoice::Cotrain).then(|| {
        let shape = StateShape {
            obs_dim: d,
            action_dim: a,
            hidden: pretrain_cfg.hidden_dim,
            feature_dim: pretrain_cfg.feature_dim,
            arch: pretrain_cfg.architecture,
        };
        let nets = BprStateNets::new(shape, &mut rng_for(cfg.seed, stream::INIT, 1), &device);
        (BprState::new(nets, pretrain_cfg.lr), state_adam())
    });
    let mut encoder_arch = StateEncoderArch::default();
    let (mean, std, encoder_layers, input_dim, encoder_card) = match encoder {
        StateEncoderChoice::Cotrain => {
            let (mean, std) = ds.normalizer();
            (mean, std, Vec::new(), pretrain_cfg.feature_dim, None)
        }
        StateEncoderChoice::Raw => {
            let (mean, std) = if cfg.normalize_states.get(algo) {
                ds.normalizer()
            } else {
                (vec![0.0; d], vec![1.0; d])
            };
            (mean, std, Vec::new(), d, None)
        }
        StateEncoderChoice::Run(run) => {
            let (enc, card) = load_state_encoder(run, &device)?;
            if card.obs_dim != d {
                bail!(
                    "{}: encoder takes {}-d states, {} has {d}",
                    run.display(),
                    card.obs_dim,
                    ds.path.display()
                );
            }
            if card.dataset != args.dataset {
                // Allowed (transfer is a question of its own), but said: the report keeps such
                // runs apart (`bpr@<dataset>`) rather than pooling them with the paper's.
                eprintln!(
                    "warning: {}: the encoder was pretrained on '{}', this run trains on '{}'",
                    run.display(),
                    card.dataset,
                    args.dataset
                );
            }
            if card.paired_with != algo.name() {
                // Allowed (an ablation of its own), but said: the authors pair each backbone
                // with its own encoder.
                eprintln!(
                    "warning: {}: a {} encoder (pretrained for {}); {}'s authors pair it with \
                     `vbpr pretrain --obs state --for {}`",
                    run.display(),
                    card.architecture.name(),
                    card.paired_with,
                    algo.name(),
                    algo.name()
                );
            }
            let layers = enc.net.layers.iter().map(dense_layer).collect();
            encoder_arch = card.architecture;
            normalize_states(&mut states, &card.state_mean, &card.state_std);
            normalize_states(&mut next_states, &card.state_mean, &card.state_std);
            states = enc.features(&states, ds.len(), &device);
            next_states = enc.features(&next_states, ds.len(), &device);
            (
                card.state_mean.clone(),
                card.state_std.clone(),
                layers,
                card.feature_dim,
                Some(card),
            )
        }
    };
    if encoder_card.is_none() {
        normalize_states(&mut states, &mean, &std);
        normalize_states(&mut next_states, &mean, &std);
    }

    let mut agent = StateAgent::new(algo, input_dim, a, cfg, &device);
    if let Some(dir) = &folder.resume_from {
        agent = agent.load(dir, folder.state.update)?;
        if let Some((bpr, optim)) = &mut cotrain {
            bpr.nets = checkpoint::load_module(bpr.nets.clone(), dir, "bpr_state")?;
            *optim =
                checkpoint::load_optim(std::mem::replace(optim, state_adam()), dir, "bpr_state")?;
        }
    }
    // Only the chosen backbone's settings: the others' do not make this run another.
    let mut agent_cfg = serde_json::to_value(cfg)?;
    let sections = agent_cfg.as_object_mut().expect("a config is an object");
    for other in StateAlgo::ALL.iter().filter(|o| **o != algo) {
        sections.remove(other.name());
    }
    folder.config(
        &serde_json::json!({ "obs": "state", "algo": algo.name(), "dataset": args.dataset,
            "dataset_path": ds.path, "env": env, "encoder": encoder.to_string(),
            "encoder_card": encoder_card, "agent": agent_cfg, "device": compute.description,
            "cotrain": cotrain.as_ref().map(|_| serde_json::json!({"objective": "bpr", "pretrain": &pretrain_cfg})),
            "vbpr_version": crate::version() }),
        args.force,
    )?;
    let keep = folder
        .resume_from
        .as_ref()
        .map(|_| ("step", folder.state.update));
    let mut eval_log = JsonlWriter::open(&args.out.join("eval.jsonl"), keep)?;
    let mut metrics = JsonlWriter::open(&args.out.join("metrics.jsonl"), keep)?;
    let wall0 = folder.state.wall_s;
    let start = folder.state.update;
    let t0 = Instant::now();
    let mut last_eval = None;
    let b = cfg.batch_size;
    // Co-training draws raw (normalised) states; the agent reads the encoder's features.
    let id = if cotrain.is_some() { d } else { input_dim };
    let column = |v: &[f32], rows: &[usize]| -> Vec<f32> { rows.iter().map(|&r| v[r]).collect() };
    let not_done: Vec<f32> = ds.dones.iter().map(|x| 1.0 - x).collect();
    while folder.state.update < cfg.steps {
        let u = folder.state.update;
        let mut rng = rng_for(cfg.seed, stream::TRAIN_STEP, u);
        let rows = batch_rows(ds.len(), b, &mut rng);
        let mut batch = StateBatch {
            state: matrix(&gather(&states, id, &rows), b, id, &device),
            action: matrix(&gather(&ds.actions, a, &rows), b, a, &device),
            reward: matrix(&column(&ds.rewards, &rows), b, 1, &device),
            next_state: matrix(&gather(&next_states, id, &rows), b, id, &device),
            not_done: matrix(&column(&not_done, &rows), b, 1, &device),
        };
        if let Some((bpr, optim)) = &mut cotrain {
            // The encoder's BPR step first, then the agent on its features, detached.
            let bpr_loss = bpr.step(batch.state.clone(), batch.action.clone(), optim);
            folder.state.interval.bpr += bpr_loss.into_scalar::<f32>() as f64;
            let encoder = crate::model::params::detached_copy(&bpr.nets.encoder);
            batch.state = encoder.forward(batch.state).detach();
            batch.next_state = encoder.forward(batch.next_state).detach();
        }
        let values = agent.step(&batch, &mut rng, &device);
        if !values.critic_loss.is_finite() {
            bail!(
                "{} on state: the critic loss is not finite at update {u}",
                algo.name()
            );
        }
        let interval = &mut folder.state.interval;
        interval.critic += values.critic_loss;
        interval.updates += 1;
        if let Some(l) = values.actor_loss {
            interval.actor += l;
            interval.actor_updates += 1;
        }
        if let Some([q_mean, q_max, bc]) = values.actor_terms {
            interval.q_max = if interval.actor_updates == 1 {
                q_max
            } else {
                interval.q_max.max(q_max)
            };
            interval.q_mean += q_mean;
            interval.bc += bc;
        }
        interval.cql += values.cql.unwrap_or(0.0);
        interval.diversity += values.diversity.unwrap_or(0.0);
        folder.state.update += 1;
        let step = folder.state.update;
        let eval_due = step.is_multiple_of(cfg.eval_every) || step == cfg.steps;
        // A log line at every evaluation too: checkpoints are taken there, so no log interval
        // straddles one and a resumed run's lines equal an uninterrupted run's.
        if step.is_multiple_of(cfg.log_every) || eval_due {
            let wall_s = folder.wall_s(wall0);
            let interval = &folder.state.interval;
            let n = interval.updates as f64;
            metrics.write(&StateAgentLine {
                step,
                critic_loss: interval.critic / n,
                actor_loss: (interval.actor_updates > 0)
                    .then(|| interval.actor / interval.actor_updates as f64),
                cql: (algo == StateAlgo::Cql).then(|| interval.cql / n),
                q_diversity: (algo == StateAlgo::Edac && cfg.edac.eta > 0.0)
                    .then(|| interval.diversity / n),
                bpr_loss: cotrain.is_some().then(|| interval.bpr / n),
                q_mean: (algo == StateAlgo::Td3bc && interval.actor_updates > 0)
                    .then(|| interval.q_mean / interval.actor_updates as f64),
                q_max: (algo == StateAlgo::Td3bc && interval.actor_updates > 0)
                    .then_some(interval.q_max),
                bc: (algo == StateAlgo::Td3bc && interval.actor_updates > 0)
                    .then(|| interval.bc / interval.actor_updates as f64),
                wall_s,
            })?;
            folder.state.interval = IntervalSums::default();
        }
        if eval_due {
            let (encoder, arch) = match &cotrain {
                Some((bpr, _)) => {
                    let e = &bpr.nets.encoder;
                    (e.net.layers.iter().map(dense_layer).collect(), e.arch)
                }
                None => (encoder_layers.clone(), encoder_arch),
            };
            let layers = chain_layers(encoder, arch, agent.policy_layers());
            let policy = StatePolicyFile {
                state_mean: mean.clone(),
                state_std: std.clone(),
                mlp: MlpPolicyFile {
                    task: env.to_string(),
                    step,
                    eval_return: f64::NAN,
                    action_dim: a,
                    state_dim: d,
                    layers,
                },
            };
            let seeds: Vec<u64> = (0..cfg.eval_episodes as u64)
                .map(|e| crate::rng::env_seed(crate::rng::EnvPurpose::Episode, cfg.seed, 0, e))
                .collect::<Result<_>>()?;
            let (returns, lengths): (Vec<f64>, Vec<u64>) =
                crate::behaviour::evaluate_episodes(env, &seeds, args.workers, 100_000, |s| {
                    policy.act(s)
                })?
                .into_iter()
                .unzip();
            let scores: Vec<f64> = returns
                .iter()
                .map(|&r| normalized_score(r, reference))
                .collect();
            folder.state.wall_s = folder.wall_s(wall0);
            let line = StateEvalLine {
                step,
                env: env.to_string(),
                return_mean: returns.iter().sum::<f64>() / returns.len().max(1) as f64,
                normalized_score: scores.iter().sum::<f64>() / scores.len().max(1) as f64,
                returns,
                lengths,
                normalized_scores: scores,
                wall_s: folder.state.wall_s,
            };
            if let Some(bar) = &folder.bar {
                bar.set_message(format!("score {:.1}", line.normalized_score));
            }
            // The log first: a resume from an older checkpoint drops lines past it.
            eval_log.write(&line)?;
            crate::config::write_json(
                &args.out.join("state_policy.json"),
                &StatePolicyFile {
                    mlp: MlpPolicyFile {
                        eval_return: line.return_mean,
                        ..policy.mlp
                    },
                    ..policy
                },
            )?;
            folder.checkpoint(|tmp| save_agent(&agent, cotrain.as_ref(), tmp))?;
            last_eval = Some(line);
        }
        if let Some(bar) = &folder.bar {
            bar.set_position(folder.state.update);
        }
        folder.stop_if_asked(wall0, |tmp| save_agent(&agent, cotrain.as_ref(), tmp))?;
    }
    if let Some(bar) = &folder.bar {
        bar.finish();
    }
    // A resumed run that had already reached its steps evaluated nothing now: its last
    // evaluation is the log's.
    if last_eval.is_none() {
        let path = args.out.join("eval.jsonl");
        let lines = crate::metrics::read_jsonl(&path)?;
        last_eval = lines
            .last()
            .cloned()
            .map(serde_json::from_value)
            .transpose()
            .with_context(|| format!("{}: unreadable last evaluation", path.display()))?;
    }
    let summary = StateTrainSummary {
        updates: folder.state.update,
        updates_per_s: (folder.state.update - start) as f64 / t0.elapsed().as_secs_f64().max(1e-9),
        last_eval,
        device: compute.description,
        out_dir: args.out.clone(),
    };
    // Written last: a run with a summary is finished (what `vbpr sweep` skips).
    crate::config::write_json(&args.out.join("summary.json"), &summary)?;
    Ok(summary)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_dataset_names_its_d4rl_task_in_every_spelling() {
        for (name, task) in [
            ("hopper-medium-expert-v2", Some("hopper-medium-expert")),
            (
                "halfcheetah_medium_replay-v2.hdf5",
                Some("halfcheetah-medium-replay"),
            ),
            ("mujoco/walker2d/expert-v0", Some("walker2d-expert")),
            ("/data/d4rl/hopper-medium-v5", Some("hopper-medium")),
            ("cheetah_run_medium", None),
        ] {
            assert_eq!(d4rl_task(name).as_deref(), task, "{name}");
        }
    }

    /// EDAC's N and η come from the task's row of `edac_by_dataset` in a plain `vbpr train`,
    /// and a `--config` file's own values win over the row.
    #[test]
    fn edac_takes_its_per_dataset_settings_unless_a_config_sets_them() {
        let hopper = StateAgentConfig::load_for("hopper-medium-expert-v2", None).unwrap();
        assert_eq!((hopper.edac.num_critics, hopper.edac.eta), (50, 1.0));
        let cheetah = StateAgentConfig::load_for("halfcheetah-medium-v2", None).unwrap();
        assert_eq!((cheetah.edac.num_critics, cheetah.edac.eta), (10, 1.0));
        let other = StateAgentConfig::load_for("my-own-data", None).unwrap();
        let shipped = StateAgentConfig::load(None).unwrap();
        assert_eq!(other.edac, shipped.edac);
        let file = std::env::temp_dir().join(format!("vbpr-edac-{}.json", std::process::id()));
        std::fs::write(&file, r#"{"edac": {"eta": 2.0}}"#).unwrap();
        let own = StateAgentConfig::load_for("hopper-medium-expert-v2", Some(&file)).unwrap();
        std::fs::remove_file(&file).ok();
        assert_eq!((own.edac.num_critics, own.edac.eta), (50, 2.0));
        // The authors' normalisation per backbone.
        let n = shipped.normalize_states;
        assert_eq!((n.td3bc, n.cql, n.edac), (true, false, false));
    }
}
