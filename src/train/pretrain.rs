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
use crate::data::{resolve_dataset, sample_shifts, tensors, FrameStore, Frames, StoreOptions};
use crate::device::{select_device, DeviceChoice};
use crate::metrics::JsonlWriter;
use crate::model::heads::normal_noise;
use crate::model::{BprModel, Encoder, EncoderConfig, Layout};
use crate::objective::contrastive::{ContrastModel, ContrastScoring};
use crate::objective::curl::CurlModel;
use crate::objective::inverse::InverseModel;
use crate::objective::sgi::{SgiBatch, SgiModel};
use crate::objective::{bpr_loss, rank, Objective, Rank};
use crate::rng::{rng_for, stream};
use crate::schedule::{due, RateWindow};
use anyhow::{bail, Context, Result};
use burn::optim::{GradientsParams, ModuleOptimizer};
use burn::tensor::{Device, Tensor};
use indicatif::ProgressBar;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use std::time::Instant;

pub const ENCODER_NAME: &str = "encoder";
pub const ENCODER_FILE: &str = "encoder.bpk";
pub const ENCODER_CONFIG_FILE: &str = "encoder.json";

/// Pretraining settings (defaults: `configs/pretrain.json`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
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
    /// Metrics line every `log_every` updates (mean loss over the window).
    pub log_every: u64,
    /// Effective dimension of the features on the held batch every `zeta_every` updates.
    pub zeta_every: u64,
    pub zeta_batch: usize,
    /// The paper's ζ counts eigenvalues of (Ψ/√n)ᵀ(Ψ/√n) above `zeta_epsilon`.
    pub zeta_epsilon: f64,
    /// Kumar et al.'s srank leaves out a `srank_delta` share of the singular-value mass.
    pub srank_delta: f64,
    /// Atomic checkpoint every `checkpoint_every` updates.
    pub checkpoint_every: u64,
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

    fn validate(&self) -> Result<()> {
        if self.batch_size == 0 || self.steps == 0 {
            bail!("steps and batch_size must be at least 1");
        }
        if !(self.lr.is_finite() && self.lr > 0.0) {
            bail!("lr must be a positive number, got {}", self.lr);
        }
        if self.log_every == 0 || self.checkpoint_every == 0 || self.zeta_every == 0 {
            bail!("log_every, checkpoint_every and zeta_every must be at least 1");
        }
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
    let r = rank(&values, rows, cols, cfg.zeta_epsilon, cfg.srank_delta);
    (r, saturated)
}

/// A BPR batch: uniform samples with one shift each (obs only), as pixels and actions —
/// assembled on the device when the frame store lives there.
pub fn bpr_batch(
    store: &FrameStore,
    gpu: Option<&GpuFrameStore>,
    cfg: &PretrainConfig,
    rng: &mut impl rand::Rng,
    device: &Device,
) -> (Tensor<4>, Tensor<2>) {
    let b = cfg.batch_size;
    let ids = store.sample_ids(rng, b);
    let shifts = cfg.augment.then(|| sample_shifts(rng, b, cfg.pad));
    if let Some(gpu) = gpu {
        let batch = gpu.batch(&ids, shifts.as_deref().map(|s| (s, s)), cfg.pad, false);
        return (batch.obs, batch.action);
    }
    let batch = store.batch(
        &ids,
        shifts.as_deref().map(|s| (s, s)),
        cfg.pad,
        Frames::Obs,
    );
    let obs = tensors::obs(&batch, store.obs_channels(), store.image_size(), device);
    let action = tensors::matrix(&batch.action, b, store.action_dim(), device);
    (obs, action)
}

/// The network an objective trains: the shared encoder and the objective's own head. (One
/// lives per run; the variants' size difference does not matter.)
#[derive(Clone)]
#[allow(clippy::large_enum_variant)]
pub enum PretrainModel {
    Bpr(BprModel),
    Inverse(InverseModel),
    Curl(CurlModel),
    Contrast(ContrastModel),
    Sgi(SgiModel),
}

/// One objective's batch: an observation, a second one (another shift of it for CURL, the
/// observation `ahead` steps later for the time-pairing objectives), and the action; SGI's
/// batch has its goals and action noise as well.
pub struct PretrainBatch {
    pub obs: Tensor<4>,
    pub second: Option<Tensor<4>>,
    pub action: Tensor<2>,
    pub sgi: Option<SgiExtra>,
}

/// What an SGI batch has beyond the time pair: the goal observations and the action noises of
/// the TD target and the actor.
pub struct SgiExtra {
    pub goal_obs: Tensor<4>,
    pub noise_next: Tensor<2>,
    pub noise_actor: Tensor<2>,
}

impl PretrainModel {
    pub fn new(
        cfg: &PretrainConfig,
        enc: &EncoderConfig,
        action_dim: usize,
        rng: &mut impl rand::Rng,
        device: &Device,
    ) -> Self {
        if cfg.objective == Objective::Bpr {
            return Self::Bpr(BprModel::new(
                enc,
                cfg.layout,
                cfg.predictor_hidden,
                action_dim,
                rng,
                device,
            ));
        }
        let encoder = Encoder::new(enc, rng, device);
        let d = enc.feature_dim;
        match cfg.objective {
            Objective::Inverse => Self::Inverse(InverseModel::new(
                encoder,
                d,
                cfg.predictor_hidden,
                action_dim,
                rng,
                device,
            )),
            Objective::Curl => Self::Curl(CurlModel::new(encoder, d, rng, device)),
            Objective::Homer | Objective::Driml => {
                Self::Contrast(ContrastModel::new(encoder, d, action_dim, rng, device))
            }
            Objective::Sgi => Self::Sgi(SgiModel::new(
                encoder,
                d,
                cfg.predictor_hidden,
                action_dim,
                rng,
                device,
            )),
            Objective::Bpr => unreachable!("handled above"),
        }
    }

    pub fn encoder(&self) -> &Encoder {
        match self {
            Self::Bpr(m) => &m.encoder,
            Self::Inverse(m) => &m.encoder,
            Self::Curl(m) => &m.encoder,
            Self::Contrast(m) => &m.encoder,
            Self::Sgi(m) => &m.encoder,
        }
    }

    /// One update: the objective's loss, backward, one Adam step over encoder and head (and,
    /// for CURL, the key encoder's EMA step). Returns the updated model and the loss.
    pub fn update(
        self,
        optim: &mut ModuleOptimizer,
        cfg: &PretrainConfig,
        batch: PretrainBatch,
    ) -> (Self, Tensor<1>) {
        fn step<M: burn::module::Module>(
            model: M,
            loss: Tensor<1>,
            optim: &mut ModuleOptimizer,
            lr: f64,
        ) -> (M, Tensor<1>) {
            let grads = GradientsParams::from_grads(loss.backward(), &model);
            (optim.step(lr, model, grads), loss.detach())
        }
        let second = || {
            batch
                .second
                .clone()
                .expect("this objective's batch has two observations")
        };
        match self {
            Self::Bpr(m) => {
                let loss = bpr_loss(m.forward(batch.obs), batch.action);
                let (m, l) = step(m, loss, optim, cfg.lr);
                (Self::Bpr(m), l)
            }
            Self::Inverse(m) => {
                let loss = m.loss(batch.obs.clone(), second(), batch.action.clone());
                let (m, l) = step(m, loss, optim, cfg.lr);
                (Self::Inverse(m), l)
            }
            Self::Curl(m) => {
                let loss = m.loss(batch.obs.clone(), second());
                let (m, l) = step(m, loss, optim, cfg.lr);
                (Self::Curl(m.update_key(cfg.curl_tau)), l)
            }
            Self::Contrast(m) => {
                let loss = m.loss(
                    batch.obs.clone(),
                    second(),
                    batch.action.clone(),
                    cfg.contrast_scoring,
                    cfg.contrast_temperature,
                );
                let (m, l) = step(m, loss, optim, cfg.lr);
                (Self::Contrast(m), l)
            }
            Self::Sgi(m) => {
                let extra = batch.sgi.expect("an SGI batch");
                let (m, l) = m.update(
                    optim,
                    cfg.lr,
                    cfg.sgi_tau,
                    SgiBatch {
                        obs: batch.obs,
                        next_obs: batch.second.expect("an SGI batch has s_{t+1}"),
                        goal_obs: extra.goal_obs,
                        action: batch.action,
                        noise_next: extra.noise_next,
                        noise_actor: extra.noise_actor,
                    },
                );
                (Self::Sgi(m), l)
            }
        }
    }

    fn save(&self, dir: &Path) -> Result<()> {
        match self {
            Self::Bpr(m) => checkpoint::save_module(m, dir, "model"),
            Self::Inverse(m) => checkpoint::save_module(m, dir, "model"),
            Self::Curl(m) => checkpoint::save_module(m, dir, "model"),
            Self::Contrast(m) => checkpoint::save_module(m, dir, "model"),
            Self::Sgi(m) => checkpoint::save_module(m, dir, "model"),
        }
    }

    fn load(self, dir: &Path) -> Result<Self> {
        Ok(match self {
            Self::Bpr(m) => Self::Bpr(checkpoint::load_module(m, dir, "model")?),
            Self::Inverse(m) => Self::Inverse(checkpoint::load_module(m, dir, "model")?),
            Self::Curl(m) => Self::Curl(checkpoint::load_module(m, dir, "model")?),
            Self::Contrast(m) => Self::Contrast(checkpoint::load_module(m, dir, "model")?),
            Self::Sgi(m) => Self::Sgi(checkpoint::load_module(m, dir, "model")?),
        })
    }
}

/// The batch of one update for `cfg.objective`, from the update's generator. BPR's draw order
/// is unchanged from before the other objectives existed (same seeds → same losses).
pub fn objective_batch(
    store: &FrameStore,
    gpu: Option<&GpuFrameStore>,
    cfg: &PretrainConfig,
    rng: &mut impl rand::Rng,
    device: &Device,
) -> PretrainBatch {
    let b = cfg.batch_size;
    let (c, size) = (store.obs_channels(), store.image_size());
    let pixels = |bytes: &[u8]| tensors::pixels(bytes, [b, c, size, size], device);
    match cfg.objective {
        Objective::Bpr => {
            let (obs, action) = bpr_batch(store, gpu, cfg, rng, device);
            PretrainBatch {
                obs,
                second: None,
                action,
                sgi: None,
            }
        }
        Objective::Curl => {
            let ids = store.sample_ids(rng, b);
            let a = sample_shifts(rng, b, cfg.pad);
            let k = sample_shifts(rng, b, cfg.pad);
            let query = store.batch(&ids, Some((&a, &a)), cfg.pad, Frames::Obs);
            let key = store.batch(&ids, Some((&k, &k)), cfg.pad, Frames::Obs);
            PretrainBatch {
                obs: pixels(&query.obs),
                second: Some(pixels(&key.obs)),
                action: tensors::matrix(&query.action, b, store.action_dim(), device),
                sgi: None,
            }
        }
        Objective::Inverse | Objective::Homer | Objective::Driml | Objective::Sgi => {
            let ahead = cfg.objective.ahead().expect("a time-pairing objective");
            let ids = store
                .sample_ids_ahead(rng, b, ahead)
                .expect("checked at setup: some episode is long enough");
            let shifts = cfg.augment.then(|| {
                (
                    sample_shifts(rng, b, cfg.pad),
                    sample_shifts(rng, b, cfg.pad),
                )
            });
            let batch = store.batch_ahead(
                &ids,
                ahead,
                shifts.as_ref().map(|(x, y)| (x.as_slice(), y.as_slice())),
                cfg.pad,
            );
            // SGI's goals: a later observation of each sample's episode (sgi.rs's header),
            // drawn after the pair so the pair's draws match the other time-pairing objectives.
            let sgi = (cfg.objective == Objective::Sgi).then(|| {
                let ahead: Vec<usize> = ids
                    .iter()
                    .map(|&k| rng.random_range(1..=store.steps_left(k)))
                    .collect();
                let shifts = cfg.augment.then(|| sample_shifts(rng, b, cfg.pad));
                let a = store.action_dim();
                SgiExtra {
                    goal_obs: pixels(&store.obs_ahead(&ids, &ahead, shifts.as_deref(), cfg.pad)),
                    noise_next: normal_noise(rng, b, a, device),
                    noise_actor: normal_noise(rng, b, a, device),
                }
            });
            PretrainBatch {
                obs: pixels(&batch.obs),
                second: Some(pixels(&batch.next_obs)),
                action: tensors::matrix(&batch.action, b, store.action_dim(), device),
                sgi,
            }
        }
    }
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
    /// Always `Some` between updates (taken for the update itself).
    model: Option<PretrainModel>,
    optim: ModuleOptimizer,
    state: TrainState,
    start_step: u64,
    held: Tensor<4>,
    metrics: JsonlWriter,
    bar: Option<ProgressBar>,
    window: RateWindow,
    window_loss: f64,
    started: Instant,
    last_loss: Option<f64>,
    last_rank: Option<(Rank, f64)>,
    /// The run directory's lock, held for the run's life.
    _run_dir: checkpoint::RunDir,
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
            .unwrap_or_else(|| default_out(&args.dataset, cfg.seed));
        // Locked before the (long) load: a second writer is refused at once.
        let run_dir = checkpoint::prepare_run_dir(&out, args.resume, "metrics.jsonl")?;
        let resume_from = run_dir.resume_from.clone();
        let (store, report) = FrameStore::load(&spec.files, spec.format, options)?;
        eprintln!("{}: {report}", spec.dir.display());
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
        if let Some(ahead) = cfg.objective.ahead() {
            if !store.episodes().iter().any(|e| e.len > ahead + 1) {
                bail!(
                    "{}: objective {} pairs observations {ahead} steps apart, and no episode is that long",
                    spec.dir.display(),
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
        let mut model = PretrainModel::new(
            &cfg,
            &encoder_cfg,
            action_dim,
            &mut rng_for(cfg.seed, stream::INIT, 0),
            &device,
        );
        let mut optim: ModuleOptimizer = crate::optim::adam(cfg.adam_eps);
        let mut state = TrainState {
            step: 0,
            first_loss: None,
        };
        if let Some(dir) = &resume_from {
            state = crate::config::load_json(&dir.join(checkpoint::STATE_FILE))
                .with_context(|| format!("{}: corrupt checkpoint state", dir.display()))?;
            model = model.load(dir)?;
            optim = checkpoint::load_optim(optim, dir, "model")?;
            eprintln!("{}: resuming at update {}", out.display(), state.step);
        }
        checkpoint::write_run_config(
            &out,
            resume_from.as_deref(),
            state.step,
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
        let metrics = JsonlWriter::open(&out.join("metrics.jsonl"), Some(("step", state.step)))?;
        let held = {
            let mut rng = rng_for(cfg.seed, stream::HELD_BATCH, 0);
            let ids = store.sample_ids(&mut rng, cfg.zeta_batch.max(1));
            let batch = store.batch(&ids, None, cfg.pad, Frames::Obs);
            tensors::obs(&batch, store.obs_channels(), store.image_size(), &device)
        };
        let gpu = gpu_frame_store(
            &store,
            &device,
            cfg.gpu_batches && cfg.objective == Objective::Bpr,
        )?;
        let bar = (!args.quiet).then(|| crate::progress::bar(cfg.steps, "updates"));
        if let Some(bar) = &bar {
            bar.set_position(state.step);
        }
        Ok(Workspace {
            start_step: state.step,
            cfg,
            store,
            gpu,
            out,
            device,
            device_name: compute.description,
            model: Some(model),
            optim,
            state,
            held,
            metrics,
            bar,
            window: RateWindow::default(),
            window_loss: 0.0,
            started: Instant::now(),
            last_loss: None,
            last_rank: None,
            _run_dir: run_dir,
        })
    }

    /// The loop: one update of the objective per step, then whatever is due (log, ζ,
    /// checkpoint).
    pub fn train(&mut self) -> Result<()> {
        let cfg = self.cfg.clone();
        while self.state.step < cfg.steps {
            let mut rng = rng_for(cfg.seed, stream::TRAIN_STEP, self.state.step);
            let batch =
                objective_batch(&self.store, self.gpu.as_ref(), &cfg, &mut rng, &self.device);
            // The model moves through the update (a clone would share every parameter buffer
            // with the one kept here, and Adam could not update them in place).
            let model = self
                .model
                .take()
                .expect("the model is back after every update");
            let (model, loss) = model.update(&mut self.optim, &cfg, batch);
            self.model = Some(model);
            let value = loss.into_scalar::<f32>() as f64;
            if !value.is_finite() {
                bail!(
                    "{}: {} loss became {value} at update {}",
                    self.out.display(),
                    cfg.objective.name(),
                    self.state.step + 1
                );
            }
            self.state.step += 1;
            self.state.first_loss.get_or_insert(value);
            self.last_loss = Some(value);
            self.window_loss += value;
            self.window.tick();
            let (s, last) = (self.state.step, cfg.steps);
            let with_zeta = due(s, cfg.zeta_every, last);
            if with_zeta {
                self.last_rank = Some(features_rank(self.model().encoder(), &self.held, &cfg));
            }
            if due(s, cfg.log_every, last) {
                self.log(value, with_zeta)?;
            }
            if due(s, cfg.checkpoint_every, last) {
                self.snapshot()?;
            }
            if let Some(bar) = &self.bar {
                bar.set_position(s);
                bar.set_message(format!("{} loss {value:.4}", cfg.objective.name()));
            }
        }
        Ok(())
    }

    fn model(&self) -> &PretrainModel {
        self.model
            .as_ref()
            .expect("the model is back after every update")
    }

    fn log(&mut self, value: f64, with_zeta: bool) -> Result<()> {
        let n = self.window.count().max(1) as f64;
        self.metrics.write(&MetricsLine {
            step: self.state.step,
            loss: self.window_loss / n,
            loss_last: value,
            updates_per_s: self.window.take_rate(),
            elapsed_s: self.started.elapsed().as_secs_f64(),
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

    fn snapshot(&self) -> Result<()> {
        checkpoint::save(&self.out, |tmp| {
            self.model().save(tmp)?;
            checkpoint::save_optim(&self.optim, tmp, "model")?;
            write_json(&tmp.join(checkpoint::STATE_FILE), &self.state)
        })
        .with_context(|| format!("{}: writing checkpoint", self.out.display()))
    }

    /// The trained encoder (`encoder.bpk` + `encoder.json`) and the summary.
    pub fn finish(self) -> Result<PretrainSummary> {
        if let Some(bar) = &self.bar {
            bar.finish();
        }
        checkpoint::save_module(self.model().encoder(), &self.out, ENCODER_NAME)?;
        let seconds = self.started.elapsed().as_secs_f64();
        let summary = PretrainSummary {
            out_dir: self.out.clone(),
            steps: self.state.step,
            first_loss: self.state.first_loss,
            final_loss: self.last_loss,
            final_zeta: self.last_rank.map(|r| r.0.zeta),
            final_srank: self.last_rank.map(|r| r.0.srank),
            final_saturated: self.last_rank.map(|r| r.1),
            layout: self.cfg.layout,
            objective: self.cfg.objective,
            updates_per_s: (self.state.step - self.start_step) as f64 / seconds.max(1e-9),
            device: self.device_name,
            seconds,
        };
        write_json(&self.out.join("summary.json"), &summary)?;
        Ok(summary)
    }
}

/// `encoder.json`: the encoder's shapes and the layout it was pretrained in.
#[derive(Clone, Copy, Debug, Serialize, Deserialize)]
pub struct EncoderCard {
    #[serde(flatten)]
    pub config: EncoderConfig,
    /// Absent in runs made before layouts existed: those are the paper's.
    #[serde(default)]
    pub layout: Layout,
    /// The objective that trained it (absent before objectives existed: BPR).
    #[serde(default)]
    pub objective: Objective,
}

/// Load a pretrained encoder from a `vbpr pretrain` output directory.
pub fn load_encoder(run_dir: &Path, device: &Device) -> Result<(Encoder, EncoderCard)> {
    let card: EncoderCard = crate::config::load_json(&run_dir.join(ENCODER_CONFIG_FILE))?;
    let mut rng = rng_for(0, stream::INIT, 0);
    let encoder = checkpoint::load_module(
        Encoder::new(&card.config, &mut rng, device),
        run_dir,
        ENCODER_NAME,
    )?;
    Ok((encoder, card))
}
