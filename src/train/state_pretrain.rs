//! `vbpr pretrain --obs state`: BPR (or the inverse model, or HOMER) on a state dataset, the
//! encoder the authors pair with the chosen backbone, with ζ and srank on a held batch at every
//! log line; checkpointed and resumed exactly through the shared [`RunFolder`].

use super::run_folder::{load_dataset, open_folder, IntervalSums, RunFolder, StateRunArgs};
use super::state_settings::StatePretrainConfig;
use crate::checkpoint;
use crate::device::select_device;
use crate::metrics::JsonlWriter;
use crate::model::state_encoder::{normalize_states, save_state_encoder, StateEncoderCard};
use crate::objective::bpr_state::state_adam;
use crate::objective::state_source::{batch_rows, gather, StateSource};
use crate::objective::{Objective, StateObjective, StateShape};
use crate::rng::{rng_for, stream};
use anyhow::{bail, Result};
use burn::optim::ModuleOptimizer;
use burn::tensor::Device;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use std::time::Instant;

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

/// Pretrain the state encoder with `objective` (BPR, the inverse model or HOMER: `Objective::ON_STATE`):
/// set up, loop, finish.
pub fn pretrain_state(
    args: &StateRunArgs,
    objective: Objective,
    cfg: &StatePretrainConfig,
) -> Result<StatePretrainSummary> {
    let mut ws = StatePretraining::new(args, objective, cfg)?;
    ws.train()?;
    ws.finish()
}

/// A running `vbpr pretrain --obs state`.
struct StatePretraining<'a> {
    args: &'a StateRunArgs,
    objective: Objective,
    cfg: &'a StatePretrainConfig,
    folder: RunFolder,
    model: Box<StateObjective>,
    optim: ModuleOptimizer,
    /// The optimizer's checkpoint name: the objective's networks' (`bpr_state`, …).
    optim_name: String,
    log: JsonlWriter,
    /// The dataset's states and next states, normalised, and the statistics they were
    /// normalised with (the encoder's card carries them).
    states: Vec<f32>,
    next_states: Vec<f32>,
    actions: Vec<f32>,
    obs_dim: usize,
    action_dim: usize,
    mean: Vec<f32>,
    std: Vec<f32>,
    /// The held batch ζ is measured on: fixed rows, from their own generator.
    held: Vec<f32>,
    held_rows: usize,
    device: Device,
    device_name: String,
    start: u64,
    t0: Instant,
    first_loss: Option<f64>,
    final_loss: Option<f64>,
}

impl<'a> StatePretraining<'a> {
    /// The folder (locked first), the dataset normalised, the objective and its optimizer —
    /// with `--resume`, as the last checkpoint left them.
    fn new(
        args: &'a StateRunArgs,
        objective: Objective,
        cfg: &'a StatePretrainConfig,
    ) -> Result<Self> {
        if cfg.batch_size == 0 || cfg.log_every == 0 {
            bail!("state pretraining needs batch_size and log_every >= 1");
        }
        let folder = open_folder(args, "metrics.jsonl", cfg.steps)?;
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
        let log = JsonlWriter::open(
            &args.out.join("metrics.jsonl"),
            folder
                .resume_from
                .as_ref()
                .map(|_| ("step", folder.state.update)),
        )?;
        let held_rows = batch_rows(
            ds.len(),
            cfg.rank.zeta_batch.max(1),
            &mut rng_for(cfg.seed, stream::HELD_BATCH, 0),
        );
        let held = gather(&states, d, &held_rows);
        let mut next_states = ds.next_observations.clone();
        normalize_states(&mut next_states, &mean, &std);
        Ok(StatePretraining {
            start: folder.state.update,
            t0: Instant::now(),
            args,
            objective,
            cfg,
            folder,
            model,
            optim,
            optim_name,
            log,
            states,
            next_states,
            actions: ds.actions,
            obs_dim: d,
            action_dim: a,
            mean,
            std,
            held,
            held_rows: held_rows.len(),
            device,
            device_name: compute.description,
            first_loss: None,
            final_loss: None,
        })
    }

    /// The loop: one update per step; a metrics line with ζ and a checkpoint every
    /// `log_every`; a stop or a wall-clock checkpoint between two updates.
    fn train(&mut self) -> Result<()> {
        let cfg = self.cfg;
        while self.folder.state.update < cfg.steps {
            let u = self.folder.state.update;
            let mut rng = rng_for(cfg.seed, stream::TRAIN_STEP, u);
            let source = StateSource {
                states: &self.states,
                next_states: &self.next_states,
                actions: &self.actions,
                obs_dim: self.obs_dim,
                action_dim: self.action_dim,
                batch_size: cfg.batch_size,
                device: &self.device,
            };
            let loss = self
                .model
                .update(&source, &mut rng, &mut self.optim)
                .into_scalar::<f32>() as f64;
            if !loss.is_finite() {
                bail!(
                    "{} on state: the loss is not finite at update {u}",
                    self.objective.name()
                );
            }
            self.first_loss.get_or_insert(loss);
            let state = &mut self.folder.state;
            state.interval.critic += loss;
            state.interval.updates += 1;
            state.update += 1;
            if state.update.is_multiple_of(cfg.log_every) || state.update == cfg.steps {
                self.log()?;
            }
            if let Some(bar) = &self.folder.bar {
                bar.set_position(self.folder.state.update);
            }
            let (model, optim, name) = (self.model.as_ref(), &self.optim, &self.optim_name);
            self.folder.boundary(|tmp| save(model, optim, name, tmp))?;
        }
        Ok(())
    }

    /// The interval's mean loss with ζ and srank of the held batch's features, then the
    /// checkpoint (an interval ends here, so its sums are zero in it).
    fn log(&mut self) -> Result<()> {
        let features = self
            .model
            .encoder()
            .features(&self.held, self.held_rows, &self.device);
        let r = crate::objective::rank(
            &features,
            self.held_rows,
            self.cfg.feature_dim,
            &self.cfg.rank,
        );
        self.folder.state.wall_s = self.folder.wall_s();
        let state = &self.folder.state;
        let line = StatePretrainLine {
            step: state.update,
            loss: state.interval.critic / state.interval.updates as f64,
            zeta: r.zeta,
            srank: r.srank,
            wall_s: state.wall_s,
        };
        self.final_loss = Some(line.loss);
        self.log.write(&line)?;
        self.folder.state.interval = IntervalSums::default();
        let (model, optim, name) = (self.model.as_ref(), &self.optim, &self.optim_name);
        self.folder.checkpoint(|tmp| save(model, optim, name, tmp))
    }

    /// The encoder and its card, then the summary (written last: a run with a summary is
    /// finished, what `vbpr sweep` skips).
    fn finish(self) -> Result<StatePretrainSummary> {
        let cfg = self.cfg;
        let card = StateEncoderCard {
            obs_dim: self.obs_dim,
            architecture: cfg.architecture,
            paired_with: cfg.paired_with.name().into(),
            hidden_dim: cfg.hidden_dim,
            feature_dim: cfg.feature_dim,
            objective: self.objective.name().into(),
            dataset: self.args.dataset.clone(),
            steps: cfg.steps,
            seed: cfg.seed,
            state_mean: self.mean,
            state_std: self.std,
            vbpr_version: crate::version().to_string(),
        };
        save_state_encoder(self.model.encoder(), &card, &self.args.out)?;
        let done = self.folder.state.update - self.start;
        let summary = StatePretrainSummary {
            steps: cfg.steps,
            first_loss: self.first_loss,
            final_loss: self.final_loss,
            updates_per_s: done as f64 / self.t0.elapsed().as_secs_f64().max(1e-9),
            device: self.device_name,
            out_dir: self.args.out.clone(),
        };
        self.folder.finish(&summary)?;
        Ok(summary)
    }
}

/// A state pretraining's checkpoint files: the objective's networks and their optimizer.
fn save(model: &StateObjective, optim: &ModuleOptimizer, name: &str, tmp: &Path) -> Result<()> {
    model.save(tmp)?;
    checkpoint::save_optim(optim, tmp, name)
}
