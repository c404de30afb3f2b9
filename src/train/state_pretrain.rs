//! `vbpr pretrain --obs state`: BPR (or the inverse model, or HOMER) on a state dataset, the
//! encoder the authors pair with the chosen backbone, with ζ and srank on a held batch at every
//! log line; checkpointed and resumed exactly through the shared [`RunFolder`].

use super::run_folder::{load_dataset, IntervalSums, RunFolder, StateRunArgs};
use super::state_settings::StatePretrainConfig;
use crate::checkpoint;
use crate::device::select_device;
use crate::metrics::JsonlWriter;
use crate::model::state_encoder::{normalize_states, save_state_encoder, StateEncoderCard};
use crate::objective::bpr_state::state_adam;
use crate::objective::state_source::{batch_rows, gather, StateSource};
use crate::objective::{Objective, StateShape};
use crate::rng::{rng_for, stream};
use anyhow::{bail, Result};
use burn::tensor::Device;
use serde::{Deserialize, Serialize};
use std::path::PathBuf;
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
