//! BPR pretraining (`vbpr pretrain`): train the encoder and the action predictor together to
//! predict the direction of the dataset's action from augmented pixels; the encoder is then
//! frozen for the agents.
//!
//! Every update `t` draws its batch and shifts from the generator `(seed, TRAIN_STEP, t)`, and
//! checkpoints hold the weights and Adam's state, so a resumed run continues the exact loss
//! sequence of an uninterrupted one on CPU.

use super::checkpoint;
use super::tensors;
use crate::config::{write_json, BprConfig};
use crate::data::{resolve_dataset, sample_shifts, FrameStore, StoreOptions};
use crate::device::{select_device, DeviceChoice};
use crate::metrics::JsonlWriter;
use crate::model::{BprModel, EncoderConfig};
use crate::objective::{bpr_loss, effective_dimension};
use crate::rng::{rng_for, stream};
use anyhow::{bail, Context, Result};
use burn::optim::{AdamConfig, GradientsParams, ModuleOptimizer};
use burn::tensor::{Device, Tensor};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use std::time::Instant;

pub const ENCODER_NAME: &str = "encoder";
pub const ENCODER_FILE: &str = "encoder.bpk";
pub const ENCODER_CONFIG_FILE: &str = "encoder.json";

#[derive(Clone, Debug)]
pub struct PretrainArgs {
    pub dataset: String,
    pub data_dir: Option<PathBuf>,
    pub config: BprConfig,
    pub device: DeviceChoice,
    pub out: Option<PathBuf>,
    pub resume: bool,
    /// No progress bar (tests, benchmarks).
    pub quiet: bool,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct PretrainSummary {
    pub out_dir: PathBuf,
    pub steps: u64,
    pub first_loss: Option<f64>,
    pub final_loss: Option<f64>,
    pub final_zeta: Option<usize>,
    pub updates_per_s: f64,
    pub device: String,
    /// Wall-clock seconds of this invocation's updates.
    pub seconds: f64,
}

/// What a checkpoint's `state.json` records.
#[derive(Clone, Debug, Serialize, Deserialize)]
struct TrainState {
    step: u64,
    first_loss: Option<f64>,
}

/// One line of `metrics.jsonl`.
#[derive(Serialize)]
struct MetricsLine {
    step: u64,
    /// Mean loss over the updates since the previous line.
    loss: f64,
    loss_last: f64,
    updates_per_s: f64,
    elapsed_s: f64,
    #[serde(skip_serializing_if = "Option::is_none")]
    zeta: Option<usize>,
}

/// Everything saved beside the weights so that a run can be read on its own.
#[derive(Serialize)]
struct ResolvedConfig<'a> {
    vbpr_version: &'a str,
    dataset: &'a crate::data::DatasetSpec,
    device: &'a str,
    encoder: EncoderConfig,
    action_dim: usize,
    transitions: usize,
    bpr: &'a BprConfig,
}

/// The default output directory: `runs/<dataset>/bpr-<seed>`.
pub fn default_out(dataset: &str, seed: u64) -> PathBuf {
    let name: String = dataset
        .trim_end_matches('/')
        .rsplit('/')
        .next()
        .unwrap_or(dataset)
        .chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || c == '_' || c == '-' {
                c
            } else {
                '_'
            }
        })
        .collect();
    PathBuf::from("runs").join(name).join(format!("bpr-{seed}"))
}

fn validate(cfg: &BprConfig) -> Result<()> {
    if cfg.batch_size == 0 || cfg.steps == 0 {
        bail!("steps and batch_size must be at least 1");
    }
    if !(cfg.lr.is_finite() && cfg.lr > 0.0) {
        bail!("lr must be a positive number, got {}", cfg.lr);
    }
    if cfg.log_every == 0 || cfg.checkpoint_every == 0 || cfg.zeta_every == 0 {
        bail!("log_every, checkpoint_every and zeta_every must be at least 1");
    }
    Ok(())
}

/// ζ of the encoder's features on the held batch.
fn zeta(model: &BprModel, held: &Tensor<4>, epsilon: f64) -> usize {
    let features = model.encoder.forward(held.clone()).detach();
    let [rows, cols] = features.dims();
    effective_dimension(&tensors::to_vec(features), rows, cols, epsilon)
}

pub fn pretrain(args: PretrainArgs) -> Result<PretrainSummary> {
    let cfg = &args.config;
    validate(cfg)?;
    let spec = resolve_dataset(&args.dataset, args.data_dir.as_deref())?;
    let options = StoreOptions {
        frame_stack: cfg.frame_stack,
        nstep: cfg.nstep,
        gamma: cfg.gamma,
    };
    let (store, report) = FrameStore::load(&spec.files, spec.format, options)?;
    eprintln!("{}: {report}", spec.dir.display());
    let zero = store.zero_norm_action_rows();
    if let Some(&row) = zero.first() {
        let (file, r) = store.locate(row);
        bail!(
            "{}: {} of {} actions have zero norm (first at row {r}); BPR predicts the action's \
             direction, which is undefined for them (was this recorded with a zero policy?)",
            file.display(),
            zero.len(),
            store.len()
        );
    }

    let out = args
        .out
        .clone()
        .unwrap_or_else(|| default_out(&args.dataset, cfg.seed));
    let resume_from = checkpoint::prepare_run_dir(&out, args.resume, "metrics.jsonl")?;

    let compute = select_device(args.device)?;
    let base: Device = compute.device.clone();
    let device = base.clone().autodiff();
    device.seed(cfg.seed);
    let encoder_cfg = EncoderConfig {
        image_size: store.image_size(),
        in_channels: store.obs_channels(),
        conv_channels: cfg.conv_channels,
        feature_dim: cfg.feature_dim,
    };
    let action_dim = store.action_dim();
    let mut model = BprModel::new(
        &encoder_cfg,
        cfg.predictor_hidden,
        action_dim,
        &mut rng_for(cfg.seed, stream::INIT, 0),
        &device,
    );
    let mut optim: ModuleOptimizer = AdamConfig::new().init();
    let mut state = TrainState {
        step: 0,
        first_loss: None,
    };
    if let Some(dir) = &resume_from {
        let text = std::fs::read_to_string(dir.join(checkpoint::STATE_FILE))
            .with_context(|| format!("{}: cannot read checkpoint state", dir.display()))?;
        state = serde_json::from_str(&text)
            .with_context(|| format!("{}: corrupt checkpoint state", dir.display()))?;
        model = checkpoint::load_module(model, dir, "model")?;
        optim = optim.load(dir.join("optim.bpk")).map_err(|e| {
            anyhow::anyhow!("{}: cannot load optimizer state ({e:?})", dir.display())
        })?;
        eprintln!("{}: resuming at update {}", out.display(), state.step);
    }

    write_json(
        &out.join("config.json"),
        &ResolvedConfig {
            vbpr_version: crate::version(),
            dataset: &spec,
            device: &compute.description,
            encoder: encoder_cfg,
            action_dim,
            transitions: store.len(),
            bpr: cfg,
        },
    )?;
    write_json(&out.join(ENCODER_CONFIG_FILE), &encoder_cfg)?;
    let mut metrics = JsonlWriter::open(&out.join("metrics.jsonl"), Some(("step", state.step)))?;

    let (size, channels, b) = (store.image_size(), store.obs_channels(), cfg.batch_size);
    let held = {
        let mut rng = rng_for(cfg.seed, stream::HELD_BATCH, 0);
        let ids = store.sample_ids(&mut rng, cfg.zeta_batch.max(1));
        tensors::obs(
            &store.batch(&ids, None, cfg.pad, false),
            channels,
            size,
            &device,
        )
    };

    let bar = (!args.quiet).then(|| crate::progress::bar(cfg.steps, "updates"));
    if let Some(bar) = &bar {
        bar.set_position(state.step);
    }
    let t0 = Instant::now();
    let start_step = state.step;
    let (mut window_sum, mut window_n, mut window_t) = (0.0f64, 0u64, Instant::now());
    let mut last_loss = None;
    let mut last_zeta = None;
    let save = |model: &BprModel, optim: &ModuleOptimizer, state: &TrainState| -> Result<()> {
        checkpoint::save(&out, |tmp| {
            checkpoint::save_module(model, tmp, "model")?;
            optim
                .save(tmp.join("optim.bpk"))
                .map_err(|e| anyhow::anyhow!("cannot save optimizer ({e:?})"))?;
            write_json(&tmp.join(checkpoint::STATE_FILE), state)
        })
        .with_context(|| format!("{}: writing checkpoint", out.display()))
    };

    while state.step < cfg.steps {
        let mut rng = rng_for(cfg.seed, stream::TRAIN_STEP, state.step);
        let ids = store.sample_ids(&mut rng, b);
        let shifts = cfg.augment.then(|| sample_shifts(&mut rng, b, cfg.pad));
        let batch = store.batch(&ids, shifts.as_deref().map(|s| (s, s)), cfg.pad, false);
        let obs = tensors::obs(&batch, channels, size, &device);
        let action = tensors::matrix(&batch.action, b, action_dim, &device);
        let loss = bpr_loss(model.forward(obs), action);
        let value = loss.clone().into_scalar::<f32>() as f64;
        if !value.is_finite() {
            bail!(
                "{}: BPR loss became {value} at update {}",
                out.display(),
                state.step + 1
            );
        }
        let grads = GradientsParams::from_grads(loss.backward(), &model);
        model = optim.step(cfg.lr, model, grads);
        state.step += 1;
        state.first_loss.get_or_insert(value);
        last_loss = Some(value);
        window_sum += value;
        window_n += 1;
        let done = state.step == cfg.steps;
        if state.step % cfg.zeta_every == 0 || done {
            last_zeta = Some(zeta(&model, &held, cfg.zeta_epsilon));
        }
        if state.step % cfg.log_every == 0 || done {
            let dt = window_t.elapsed().as_secs_f64().max(1e-9);
            metrics.write(&MetricsLine {
                step: state.step,
                loss: window_sum / window_n as f64,
                loss_last: value,
                updates_per_s: window_n as f64 / dt,
                elapsed_s: t0.elapsed().as_secs_f64(),
                zeta: if state.step % cfg.zeta_every == 0 || done {
                    last_zeta
                } else {
                    None
                },
            })?;
            (window_sum, window_n, window_t) = (0.0, 0, Instant::now());
        }
        if state.step % cfg.checkpoint_every == 0 || done {
            save(&model, &optim, &state)?;
        }
        if let Some(bar) = &bar {
            bar.set_position(state.step);
            bar.set_message(format!("bpr loss {value:.4}"));
        }
    }
    if let Some(bar) = &bar {
        bar.finish();
    }
    checkpoint::save_module(&model.encoder, &out, ENCODER_NAME)?;
    let trained = state.step - start_step;
    let summary = PretrainSummary {
        out_dir: out.clone(),
        steps: state.step,
        first_loss: state.first_loss,
        final_loss: last_loss,
        final_zeta: last_zeta,
        updates_per_s: trained as f64 / t0.elapsed().as_secs_f64().max(1e-9),
        device: compute.description.clone(),
        seconds: t0.elapsed().as_secs_f64(),
    };
    write_json(&out.join("summary.json"), &summary)?;
    Ok(summary)
}

/// Load a pretrained encoder from a `vbpr pretrain` output directory.
pub fn load_encoder(
    run_dir: &Path,
    device: &Device,
) -> Result<(crate::model::Encoder, EncoderConfig)> {
    let cfg: EncoderConfig = crate::config::load_json(&run_dir.join(ENCODER_CONFIG_FILE))?;
    let mut rng = rng_for(0, stream::INIT, 0);
    let encoder = checkpoint::load_module(
        crate::model::Encoder::new(&cfg, &mut rng, device),
        run_dir,
        ENCODER_NAME,
    )?;
    Ok((encoder, cfg))
}
