//! `vbpr pretrain`: train the encoder with a representation objective — BPR by default: the
//! encoder and an action predictor learn the *direction* of the dataset's action from augmented
//! pixels — then save the encoder for the agents to freeze.
//!
//! Every update `t` draws its batch and shifts from the generator `(seed, TRAIN_STEP, t)`, and
//! checkpoints hold the weights and Adam's state, so a resumed run continues the exact loss
//! sequence of an uninterrupted one on CPU.

use crate::checkpoint;
use crate::config::write_json;
use crate::data::gpu_batch::{gpu_frame_store, GpuFrameStore};
use crate::data::{resolve_dataset, tensors, FrameStore, Frames, StoreOptions};
use crate::device::{select_device, DeviceChoice};
use crate::metrics::JsonlWriter;
use crate::model::{Encoder, EncoderConfig, Layout};
use crate::objective::contrastive::ContrastScoring;
use crate::objective::{rank, BatchSource, Objective, ObjectiveSettings, PixelObjective, Rank};
use crate::rng::{rng_for, stream};
use crate::run_folder::RunFolder;
use crate::schedule::{due, RateWindow};
use anyhow::{bail, Result};
use burn::optim::ModuleOptimizer;
use burn::tensor::{Device, Tensor};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

pub use crate::objective::card::{
    load_encoder, EncoderCard, ENCODER_CONFIG_FILE, ENCODER_FILE, ENCODER_NAME,
};

/// Pretraining settings (defaults: `configs/pretrain.json`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
// No `deny_unknown_fields` (serde refuses it beside `flatten`): `config::load` refuses a key
// the shipped config lacks, and a test holds the shipped keys to the struct's.
pub struct PretrainConfig {
    /// Gradient updates.
    pub steps: u64,
    pub batch_size: usize,
    pub lr: f64,
    /// Adam's ε (PyTorch's default 1e-8, as the BPR release uses; burn's default is 1e-5).
    pub adam_eps: f64,
    pub seed: u64,
    /// The representation objective (BPR, or one of the paper's baselines).
    pub objective: Objective,
    /// Where the predictor reads the encoder: the paper's 256-d features or, as the BPR
    /// release code, the raw conv features (BPR only).
    pub layout: Layout,
    /// CURL's key-encoder EMA rate per update (CURL's default for the encoder).
    pub curl_tau: f64,
    /// What CURL's logits read: `layernorm` (CURL's code: the LayerNorm output before the
    /// tanh) or `tanh` (the agents' features; what configs without this key trained with).
    #[serde(default = "crate::objective::curl::CurlFeatures::before_the_key")]
    pub curl_features: crate::objective::curl::CurlFeatures,
    /// SGI's target-encoder EMA rate per update (CURL's value: the paper gives none).
    pub sgi_tau: f64,
    /// HOMER's and DRIML's scoring of u_t·u_{t+k}: `driml` (its code: /√d, soft clip at 10)
    /// or `temperature` (the BPR paper's pseudocode: /τ).
    #[serde(default)]
    pub contrast_scoring: ContrastScoring,
    /// HOMER's and DRIML's InfoNCE temperature (`contrast_scoring: temperature`).
    pub contrast_temperature: f64,
    /// Encoder output (the representation the agents use).
    pub feature_dim: usize,
    pub conv_channels: usize,
    pub predictor_hidden: usize,
    pub frame_stack: usize,
    pub nstep: usize,
    pub gamma: f32,
    /// Random-shift augmentation (DrQ); `pad` pixels of replicate padding.
    pub augment: bool,
    pub pad: usize,
    /// Logging, ζ and checkpoint intervals (top-level keys in the JSON).
    #[serde(flatten)]
    pub cadence: crate::config::Cadence,
    /// On wgpu: keep the frame store on the device and assemble BPR's batches there with the
    /// WGSL shader (`shaders/batch.wgsl`); false (and the other objectives) take the CPU path.
    pub gpu_batches: bool,
}

impl Default for PretrainConfig {
    /// `configs/pretrain.json`.
    fn default() -> Self {
        crate::config::defaults("pretrain")
    }
}

impl PretrainConfig {
    pub fn load(file: Option<&Path>) -> Result<Self> {
        crate::config::load("pretrain", file)
    }

    /// The hyperparameters the objective is built with.
    pub fn objective_settings(&self) -> ObjectiveSettings {
        ObjectiveSettings {
            lr: self.lr,
            layout: self.layout,
            predictor_hidden: self.predictor_hidden,
            curl_tau: self.curl_tau,
            curl_features: self.curl_features,
            sgi_tau: self.sgi_tau,
            contrast_scoring: self.contrast_scoring,
            contrast_temperature: self.contrast_temperature,
        }
    }

    fn validate(&self) -> Result<()> {
        if self.batch_size == 0 || self.steps == 0 {
            bail!("steps and batch_size must be at least 1");
        }
        if !(self.lr.is_finite() && self.lr > 0.0) {
            bail!("lr must be a positive number, got {}", self.lr);
        }
        self.cadence.validate()?;
        Ok(())
    }
}

#[derive(Clone, Debug)]
pub struct PretrainArgs {
    pub dataset: String,
    pub data_dir: Option<PathBuf>,
    pub config: PretrainConfig,
    pub device: DeviceChoice,
    pub out: Option<PathBuf>,
    pub resume: bool,
    /// With `resume`: continue even if the configuration differs from the checkpoint's.
    pub force: bool,
    /// No progress bar (tests, benchmarks).
    pub quiet: bool,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct PretrainSummary {
    pub out_dir: PathBuf,
    pub steps: u64,
    pub first_loss: Option<f64>,
    pub final_loss: Option<f64>,
    /// The paper's ζ and Kumar et al.'s srank of the final features.
    pub final_zeta: Option<usize>,
    pub final_srank: Option<usize>,
    /// The share of final feature values beyond ±0.99 (tanh saturation).
    #[serde(default)]
    pub final_saturated: Option<f64>,
    pub layout: Layout,
    pub objective: Objective,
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
    /// The loss sum and update count since the last metrics line: nonzero only in a checkpoint
    /// written at a stop between two lines.
    #[serde(default, with = "crate::schedule::exact_f64")]
    window_loss: f64,
    #[serde(default)]
    window_updates: u64,
}

impl crate::run_folder::Counters for TrainState {
    fn done(&self) -> u64 {
        self.step
    }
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
    /// `zeta` (the paper's) and `srank` (Kumar et al.'s), on the lines that compute them.
    #[serde(flatten)]
    rank: Option<Rank>,
    /// The share of feature values the tanh has saturated (|φ| > 0.99), on the same lines:
    /// saturated features carry little more than their sign.
    #[serde(skip_serializing_if = "Option::is_none")]
    saturated: Option<f64>,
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
    pretrain: &'a PretrainConfig,
}

/// The default output directory: `runs/<dataset>/<objective>-<seed>` (`bpr-0`; the release
/// layout `bpr-release-0`).
pub fn default_out(dataset: &str, cfg: &PretrainConfig) -> PathBuf {
    let mut what = vec![cfg.objective.name()];
    if cfg.layout == Layout::Release {
        what.push("release");
    }
    PathBuf::from("runs")
        .join(checkpoint::dataset_folder(dataset))
        .join(checkpoint::run_name(&what, cfg.seed))
}

/// ζ and srank of the representation the objective trains, on the held batch: the encoder's
/// features, or in the release layout the raw conv features its predictor reads (the trunk
/// there stays untrained, so its output would measure the initialisation); and the share of
/// those values beyond ±0.99 (tanh saturation; conv features are ReLUs and never count).
fn features_rank(encoder: &Encoder, held: &Tensor<4>, cfg: &PretrainConfig) -> (Rank, f64) {
    let features = match cfg.layout {
        Layout::Paper => encoder.forward(held.clone()),
        Layout::Release => encoder.conv_features(held.clone()),
    }
    .detach();
    let [rows, cols] = features.dims();
    let values = tensors::to_vec(features);
    let saturated = match cfg.layout {
        Layout::Paper => {
            values.iter().filter(|v| v.abs() > 0.99).count() as f64 / values.len().max(1) as f64
        }
        Layout::Release => 0.0,
    };
    let r = rank(&values, rows, cols, &cfg.cadence.rank);
    (r, saturated)
}

/// Whether the objective can be trained on `store` (the dataset in `dir`): BPR needs actions
/// with a direction, the temporal objectives episodes longer than their horizon, and only BPR
/// has the release layout.
fn check_fits(cfg: &PretrainConfig, store: &FrameStore, dir: &Path) -> Result<()> {
    let zero = store.zero_norm_action_rows();
    if let (Objective::Bpr, Some(&row)) = (cfg.objective, zero.first()) {
        let (file, r) = store.locate(row);
        bail!(
            "{}: {} of {} actions have zero norm (first at row {r}); BPR predicts the action's \
             direction, which is undefined for them (was this recorded with a zero policy?)",
            file.display(),
            zero.len(),
            store.len()
        );
    }
    if let Some(ahead) = cfg.objective.ahead() {
        if !store.episodes().iter().any(|e| e.len > ahead + 1) {
            bail!(
                "{}: objective {} pairs observations {ahead} steps apart, and no episode is that long",
                dir.display(),
                cfg.objective.name()
            );
        }
    }
    if cfg.objective != Objective::Bpr && cfg.layout != Layout::Paper {
        bail!(
            "--layout release is BPR's release code; objective {} uses the paper's layout",
            cfg.objective.name()
        );
    }
    Ok(())
}

/// Pretrain an encoder: set up, loop, finish.
pub fn pretrain(args: PretrainArgs) -> Result<PretrainSummary> {
    let mut ws = Workspace::new(args)?;
    ws.train()?;
    ws.finish()
}

/// A running `vbpr pretrain`.
pub struct Workspace {
    cfg: PretrainConfig,
    store: FrameStore,
    gpu: Option<GpuFrameStore>,
    out: PathBuf,
    device: Device,
    device_name: String,
    objective: Box<PixelObjective>,
    optim: ModuleOptimizer,
    /// The lock, the counters, checkpoints, the bar.
    folder: RunFolder<TrainState>,
    start_step: u64,
    held: Tensor<4>,
    metrics: JsonlWriter,
    window: RateWindow,
    window_loss: f64,
    last_loss: Option<f64>,
    last_rank: Option<(Rank, f64)>,
}

impl Workspace {
    pub fn new(args: PretrainArgs) -> Result<Self> {
        let cfg = args.config.clone();
        cfg.validate()?;
        let spec = resolve_dataset(&args.dataset, args.data_dir.as_deref())?;
        let options = StoreOptions {
            frame_stack: cfg.frame_stack,
            nstep: cfg.nstep,
            gamma: cfg.gamma,
        };
        let out = args
            .out
            .clone()
            .unwrap_or_else(|| default_out(&args.dataset, &cfg));
        let mut folder = RunFolder::open(&out, args.resume, "metrics.jsonl", "update", || {
            TrainState {
                step: 0,
                first_loss: None,
                window_loss: 0.0,
                window_updates: 0,
            }
        })?;
        let (store, report) = FrameStore::load(&spec.files, spec.format, options)?;
        eprintln!("{}: {report}", spec.dir.display());
        check_fits(&cfg, &store, &spec.dir)?;

        let compute = select_device(args.device)?;
        let device = compute.device.clone().autodiff();
        device.seed(cfg.seed);
        let encoder_cfg = EncoderConfig {
            image_size: store.image_size(),
            in_channels: store.obs_channels(),
            conv_channels: cfg.conv_channels,
            feature_dim: cfg.feature_dim,
        };
        let action_dim = store.action_dim();
        let mut objective = cfg.objective.build(
            &cfg.objective_settings(),
            &encoder_cfg,
            action_dim,
            &mut rng_for(cfg.seed, stream::INIT, 0),
            &device,
        );
        let mut optim: ModuleOptimizer = crate::optim::adam(cfg.adam_eps);
        if let Some(dir) = &folder.resume_from {
            objective.load(dir)?;
            optim = checkpoint::load_optim(optim, dir, "model")?;
        }
        folder.config(
            &ResolvedConfig {
                vbpr_version: crate::version(),
                dataset: &spec,
                device: &compute.description,
                encoder: encoder_cfg,
                action_dim,
                transitions: store.len(),
                pretrain: &cfg,
            },
            args.force,
        )?;
        write_json(
            &out.join(ENCODER_CONFIG_FILE),
            &EncoderCard {
                config: encoder_cfg,
                layout: cfg.layout,
                objective: cfg.objective,
            },
        )?;
        let metrics = JsonlWriter::open(
            &out.join("metrics.jsonl"),
            Some(("step", folder.state.step)),
        )?;
        let held = {
            let mut rng = rng_for(cfg.seed, stream::HELD_BATCH, 0);
            let ids = store.sample_ids(&mut rng, cfg.cadence.rank.zeta_batch.max(1));
            let batch = store.batch(&ids, None, cfg.pad, Frames::Obs);
            tensors::obs(&batch, store.obs_channels(), store.image_size(), &device)
        };
        let gpu = gpu_frame_store(
            &store,
            &device,
            cfg.gpu_batches && cfg.objective == Objective::Bpr,
        )?;
        folder.show_progress(args.quiet, cfg.steps, "updates");
        folder.start_clock();
        let (window_loss, window_updates) = (folder.state.window_loss, folder.state.window_updates);
        Ok(Workspace {
            start_step: folder.state.step,
            cfg,
            store,
            gpu,
            out,
            device,
            device_name: compute.description,
            objective,
            optim,
            folder,
            held,
            metrics,
            window: RateWindow::resumed(window_updates),
            window_loss,
            last_loss: None,
            last_rank: None,
        })
    }

    /// The loop: one update of the objective per step, then whatever is due (log, ζ,
    /// checkpoint).
    pub fn train(&mut self) -> Result<()> {
        let cfg = self.cfg.clone();
        while self.folder.state.step < cfg.steps {
            let mut rng = rng_for(cfg.seed, stream::TRAIN_STEP, self.folder.state.step);
            let source = BatchSource {
                store: &self.store,
                gpu: self.gpu.as_ref(),
                batch_size: cfg.batch_size,
                augment: cfg.augment,
                pad: cfg.pad,
                device: &self.device,
            };
            let loss = self.objective.update(&source, &mut rng, &mut self.optim);
            let value = loss.into_scalar::<f32>() as f64;
            if !value.is_finite() {
                bail!(
                    "{}: {} loss became {value} at update {}",
                    self.out.display(),
                    cfg.objective.name(),
                    self.folder.state.step + 1
                );
            }
            self.folder.state.step += 1;
            self.folder.state.first_loss.get_or_insert(value);
            self.last_loss = Some(value);
            self.window_loss += value;
            self.window.tick();
            let (s, last) = (self.folder.state.step, cfg.steps);
            let with_zeta = due(s, cfg.cadence.zeta_every, last);
            if with_zeta {
                self.last_rank = Some(features_rank(self.objective.encoder(), &self.held, &cfg));
            }
            if due(s, cfg.cadence.log_every, last) {
                self.log(value, with_zeta)?;
            }
            if due(s, cfg.cadence.checkpoint_every, last) {
                self.snapshot()?;
            }
            if let Some(bar) = &self.folder.bar {
                bar.set_position(s);
                bar.set_message(format!("{} loss {value:.4}", cfg.objective.name()));
            }
            if self.folder.boundary_due() {
                self.keep_window();
                let (objective, optim) = (self.objective.as_ref(), &self.optim);
                self.folder.boundary(|tmp| save(objective, optim, tmp))?;
            }
        }
        Ok(())
    }

    fn log(&mut self, value: f64, with_zeta: bool) -> Result<()> {
        let n = self.window.count().max(1) as f64;
        self.metrics.write(&MetricsLine {
            step: self.folder.state.step,
            loss: self.window_loss / n,
            loss_last: value,
            updates_per_s: self.window.take_rate(),
            elapsed_s: self.folder.started.elapsed().as_secs_f64(),
            rank: if with_zeta {
                self.last_rank.map(|r| r.0)
            } else {
                None
            },
            saturated: if with_zeta {
                self.last_rank.map(|r| r.1)
            } else {
                None
            },
        })?;
        self.window_loss = 0.0;
        Ok(())
    }

    /// The metrics line in progress into the counters a checkpoint carries.
    fn keep_window(&mut self) {
        self.folder.state.window_loss = self.window_loss;
        self.folder.state.window_updates = self.window.count();
    }

    fn snapshot(&mut self) -> Result<()> {
        self.keep_window();
        let (objective, optim) = (self.objective.as_ref(), &self.optim);
        self.folder.checkpoint(|tmp| save(objective, optim, tmp))
    }

    /// The trained encoder (`encoder.bpk` + `encoder.json`) and the summary.
    pub fn finish(self) -> Result<PretrainSummary> {
        checkpoint::save_module(self.objective.encoder(), &self.out, ENCODER_NAME)?;
        let seconds = self.folder.started.elapsed().as_secs_f64();
        let summary = PretrainSummary {
            out_dir: self.out.clone(),
            steps: self.folder.state.step,
            first_loss: self.folder.state.first_loss,
            final_loss: self.last_loss,
            final_zeta: self.last_rank.map(|r| r.0.zeta),
            final_srank: self.last_rank.map(|r| r.0.srank),
            final_saturated: self.last_rank.map(|r| r.1),
            layout: self.cfg.layout,
            objective: self.cfg.objective,
            updates_per_s: (self.folder.state.step - self.start_step) as f64 / seconds.max(1e-9),
            device: self.device_name,
            seconds,
        };
        self.folder.finish(&summary)?;
        Ok(summary)
    }
}

/// A pixel pretraining's checkpoint files: the objective's networks and their optimizer.
fn save(objective: &PixelObjective, optim: &ModuleOptimizer, tmp: &Path) -> Result<()> {
    objective.save(tmp)?;
    checkpoint::save_optim(optim, tmp, "model")
}
