//! Speed figures: every update vbpr trains with, batch assembly, dataset load and the env
//! server — each timed exactly as the training loops run it (same batch code, same update code,
//! no read-back per update), printed as JSON lines with updates/s, ms/update and peak RSS.
//! `benches/` (cargo bench) and `vbpr bench` both run these; `scripts/torch_bench.py` is the
//! PyTorch side and `scripts/speed_table.py` puts the two side by side.

use crate::agent::{Agent, AgentConfig, Algo, ReprKind};
use crate::data::gpu_batch::gpu_frame_store;
use crate::data::names::ShardFormat;
use crate::data::{sample_shifts, FrameStore, Frames, StoreOptions};
use crate::device::{select_device, DeviceChoice};
use crate::model::{Encoder, EncoderConfig};
use crate::objective::Objective;
use crate::rng::{rng_for, stream};
use crate::synthetic::{write_synthetic_dataset, SyntheticSpec};
use crate::train::agent_loop::draw_batch;
use crate::train::features::{FeatureCache, FeatureSource};
use crate::train::PretrainConfig;
use anyhow::Result;
use serde::Serialize;
use std::time::Instant;

/// The measured paths, named as `scripts/torch_bench.py` names its twins.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
#[value(rename_all = "snake_case")]
pub enum Bench {
    /// BPR pretraining: encoder + predictor, one random shift, one Adam.
    Bpr,
    /// DrQ+BC from scratch: the encoder trained by the critic (V-D4RL's baseline).
    DrqbcScratch,
    /// DrQ+BC on a frozen BPR encoder with shifts: the encoder runs forward only.
    DrqbcFrozenShift,
    /// DrQ+BC on frozen convolutions with shifts, each head with its own trunk (the release layout).
    DrqbcFrozenConvShift,
    /// DrQ+BC on cached frozen features (`--no-augment`).
    DrqbcCached,
    /// DrQ+CQL from scratch.
    Drqcql,
    /// BC from scratch.
    Bc,
    /// Batch assembly alone: DrQ+BC's obs and next obs, both shifted, as device tensors.
    Batch,
    /// The BPR paper's baselines (its Figure 4 right), each pretraining the same encoder.
    PretrainHomer,
    PretrainDriml,
    PretrainCurl,
    PretrainInverse,
    PretrainSgi,
    /// TD3+BC on state (the D4RL half): 17-d states, 6-d actions, 2×256 MLPs.
    Td3bcState,
    /// BPR on state (the D4RL half): the 3×256 state encoder and its predictor.
    BprState,
    /// CQL on state (the D4RL half), after its behaviour-cloning phase.
    CqlState,
    /// EDAC on state (the D4RL half): N = 10 critics as one ensemble, η = 5.
    EdacState,
}

impl Bench {
    /// The D4RL half's benches (state MLPs, no pixels).
    pub fn is_state(self) -> bool {
        matches!(
            self,
            Bench::Td3bcState | Bench::BprState | Bench::CqlState | Bench::EdacState
        )
    }

    pub const UPDATES: [Bench; 7] = [
        Bench::Bpr,
        Bench::DrqbcScratch,
        Bench::DrqbcFrozenShift,
        Bench::DrqbcFrozenConvShift,
        Bench::DrqbcCached,
        Bench::Drqcql,
        Bench::Bc,
    ];

    /// Every pretraining objective, BPR first (`vbpr bench --objectives`' set).
    pub const OBJECTIVES: [Bench; 6] = [
        Bench::Bpr,
        Bench::PretrainHomer,
        Bench::PretrainDriml,
        Bench::PretrainCurl,
        Bench::PretrainInverse,
        Bench::PretrainSgi,
    ];

    /// The pretraining objective a bench times, if it is one.
    pub fn objective(self) -> Option<Objective> {
        match self {
            Bench::Bpr => Some(Objective::Bpr),
            Bench::PretrainHomer => Some(Objective::Homer),
            Bench::PretrainDriml => Some(Objective::Driml),
            Bench::PretrainCurl => Some(Objective::Curl),
            Bench::PretrainInverse => Some(Objective::Inverse),
            Bench::PretrainSgi => Some(Objective::Sgi),
            _ => None,
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            Bench::PretrainHomer => "pretrain_homer",
            Bench::PretrainDriml => "pretrain_driml",
            Bench::PretrainCurl => "pretrain_curl",
            Bench::PretrainInverse => "pretrain_inverse",
            Bench::PretrainSgi => "pretrain_sgi",
            Bench::Bpr => "bpr",
            Bench::DrqbcScratch => "drqbc_scratch",
            Bench::DrqbcFrozenShift => "drqbc_frozen_shift",
            Bench::DrqbcFrozenConvShift => "drqbc_frozen_conv_shift",
            Bench::DrqbcCached => "drqbc_cached",
            Bench::Drqcql => "drqcql",
            Bench::Bc => "bc",
            Bench::Batch => "batch",
            Bench::Td3bcState => "td3bc_state",
            Bench::BprState => "bpr_state",
            Bench::CqlState => "cql_state",
            Bench::EdacState => "edac_state",
        }
    }
}

/// One measurement.
#[derive(Clone, Debug, Serialize)]
pub struct BenchResult {
    pub bench: String,
    #[serde(rename = "impl")]
    pub implementation: &'static str,
    pub device: String,
    pub batch_size: usize,
    pub updates_per_s: f64,
    pub ms_per_update: f64,
    /// Peak resident memory of the process while this bench ran (VmHWM, reset before it).
    pub peak_rss_mb: f64,
    pub steps: u64,
    /// Where batches were assembled: "device" (the GPU-resident frame store's shader) or "cpu".
    pub batches: &'static str,
    /// vbpr's CPU kernel path (`$VBPR_CPU_KERNELS`) and the CPU's model name.
    pub kernels: &'static str,
    pub cpu: String,
    /// Multiply-add FLOPs per update counted in vbpr's GEMM kernels (every convolution and
    /// Linear product on the CPU; elementwise work not counted); None on a GPU device.
    pub gflop_per_update: Option<f64>,
    /// Achieved GFLOP/s of those products, and the FP32 peak it is measured against: every
    /// pool thread running independent FMAs on this kernel path at once (`cpu_peak`), and the
    /// GEMM kernel's best rate on a 1024² product beside it.
    pub gflops: Option<f64>,
    pub peak_gflops: Option<f64>,
    pub gemm_peak_gflops: Option<f64>,
}

/// Peak RSS so far, in MB (`VmHWM`); `reset_peak_rss` starts a new peak.
pub fn peak_rss_mb() -> f64 {
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with("VmHWM:"))
                .and_then(|l| l.split_whitespace().nth(1))
                .and_then(|kb| kb.parse::<f64>().ok())
        })
        .map_or(f64::NAN, |kb| kb / 1024.0)
}

/// Reset the kernel's peak-RSS counter of this process (Linux `clear_refs` 5).
pub fn reset_peak_rss() {
    let _ = std::fs::write("/proc/self/clear_refs", "5");
}

/// The bench's frame store: 8 synthetic episodes of 501 rows (V-D4RL's episode length) at 84 px,
/// in memory (4008 frames, 85 MB).
pub fn bench_store(options: StoreOptions) -> Result<FrameStore> {
    let spec = SyntheticSpec {
        shards: 2,
        episodes_per_shard: 4,
        rows_per_episode: 501,
        ..Default::default()
    };
    crate::synthetic::synthetic_store(&spec, options)
}

/// Time `steps` updates of `bench` after `warmup` on `device` at batch size `batch`.
pub fn measure(
    bench: Bench,
    device: DeviceChoice,
    batch: usize,
    warmup: u64,
    steps: u64,
    cpu_batches: bool,
) -> Result<BenchResult> {
    if bench.is_state() {
        return measure_state(bench, device, batch, warmup, steps);
    }
    let compute = select_device(device)?;
    let dev = compute.device.clone().autodiff();
    dev.seed(0);
    let algo = match bench {
        Bench::Drqcql => Algo::Drqcql,
        Bench::Bc => Algo::Bc,
        _ => Algo::Drqbc,
    };
    let agent_cfg = AgentConfig {
        batch_size: batch,
        augment: bench != Bench::DrqbcCached,
        ..AgentConfig::defaults(algo)
    };
    let store = bench_store(StoreOptions {
        frame_stack: agent_cfg.frame_stack,
        nstep: agent_cfg.nstep,
        ..Default::default()
    })?;
    let enc_cfg = EncoderConfig {
        image_size: store.image_size(),
        in_channels: store.obs_channels(),
        conv_channels: agent_cfg.conv_channels,
        feature_dim: agent_cfg.feature_dim,
    };
    let mut init = rng_for(0, stream::INIT, 0);
    // On wgpu, batches come from the GPU-resident frame store (the default there) unless
    // `cpu_batches` asks for the CPU path; the cached bench reads no pixels.
    let gpu = gpu_frame_store(&store, &dev, !cpu_batches && bench != Bench::DrqbcCached)?;
    let batches = if gpu.is_some() { "device" } else { "cpu" };
    let gpu = gpu.as_ref();
    reset_peak_rss();
    let step: Box<dyn FnMut(u64)> = match bench {
        Bench::Bpr
        | Bench::PretrainHomer
        | Bench::PretrainDriml
        | Bench::PretrainCurl
        | Bench::PretrainInverse
        | Bench::PretrainSgi => {
            let cfg = PretrainConfig {
                batch_size: batch,
                objective: bench.objective().expect("a pretraining bench"),
                ..PretrainConfig::default()
            };
            let mut objective = cfg.objective.build(
                &cfg.objective_settings(),
                &enc_cfg,
                store.action_dim(),
                &mut init,
                &dev,
            );
            let mut optim = crate::optim::adam(cfg.adam_eps);
            let (store, dev) = (&store, dev.clone());
            Box::new(move |u| {
                let mut rng = rng_for(0, stream::TRAIN_STEP, u);
                let source = crate::objective::BatchSource {
                    store,
                    gpu,
                    batch_size: cfg.batch_size,
                    augment: cfg.augment,
                    pad: cfg.pad,
                    device: &dev,
                };
                std::hint::black_box(objective.update(&source, &mut rng, &mut optim));
            })
        }
        Bench::Batch => {
            let (store, dev) = (&store, dev.clone());
            Box::new(move |u| {
                let mut rng = rng_for(0, stream::TRAIN_STEP, u);
                let ids = store.sample_ids(&mut rng, batch);
                let (a, b) = (
                    sample_shifts(&mut rng, batch, 4),
                    sample_shifts(&mut rng, batch, 4),
                );
                if let Some(g) = gpu {
                    let d = g.batch(&ids, Some((&a, &b)), 4, true);
                    std::hint::black_box((d.obs, d.next_obs));
                    return;
                }
                let raw = store.batch(&ids, Some((&a, &b)), 4, Frames::ObsAndNext);
                let (c, s) = (store.obs_channels(), store.image_size());
                let obs = crate::data::tensors::pixels(&raw.obs, [batch, c, s, s], &dev);
                let next = crate::data::tensors::pixels(&raw.next_obs, [batch, c, s, s], &dev);
                std::hint::black_box((obs, next));
            })
        }
        _ => {
            let (kind, encoder) = match bench {
                Bench::DrqbcFrozenShift | Bench::DrqbcCached => {
                    (ReprKind::Frozen, Encoder::new(&enc_cfg, &mut init, &dev))
                }
                Bench::DrqbcFrozenConvShift => (
                    ReprKind::FrozenConv,
                    Encoder::new(&enc_cfg, &mut init, &dev),
                ),
                _ => (ReprKind::Scratch, Encoder::new(&enc_cfg, &mut init, &dev)),
            };
            let heads = kind.heads(&enc_cfg, &agent_cfg, store.action_dim());
            let agent = Agent::new(kind, encoder, &heads, &agent_cfg, &dev);
            let cache = (bench == Bench::DrqbcCached)
                .then(|| FeatureCache::build(&store, &agent.encoder, &dev, true));
            let mut agent = Some(agent);
            let (store, dev, cfg) = (&store, dev.clone(), agent_cfg.clone());
            Box::new(move |u| {
                let mut a = agent.take().expect("agent");
                let mut rng = rng_for(0, stream::TRAIN_STEP, u);
                let source = FeatureSource {
                    encoder: &a.encoder,
                    kind: a.kind,
                    cache: cache.as_ref(),
                    next: cfg.algo != Algo::Bc,
                    gpu,
                };
                let fb = draw_batch(store, &cfg, &source, &mut rng, &dev);
                a.update(&fb, u, &mut rng);
                agent = Some(a);
            })
        }
    };
    timed(bench, &compute, batch, batches, warmup, steps, step)
}

/// Run `step` for `warmup` then `steps` updates on `compute` and report the timed ones.
fn timed(
    bench: Bench,
    compute: &crate::device::ComputeDevice,
    batch: usize,
    batches: &'static str,
    warmup: u64,
    steps: u64,
    mut step: Box<dyn FnMut(u64) + '_>,
) -> Result<BenchResult> {
    let dev = &compute.device;
    for u in 0..warmup {
        step(u);
    }
    dev.sync().ok();
    let flops0 = crate::model::cpu_gemm::flops_counted();
    let t0 = Instant::now();
    for u in warmup..warmup + steps {
        step(u);
    }
    dev.sync().ok();
    let secs = t0.elapsed().as_secs_f64();
    let flops = (crate::model::cpu_gemm::flops_counted() - flops0) as f64;
    drop(step);
    let on_cpu = crate::device::is_flex(&compute.device);
    let gflop = on_cpu.then_some(flops / steps as f64 / 1e9);
    // Measured after the timed updates (its products would count as theirs), once a process.
    let peak = on_cpu.then(crate::model::cpu_peak::measured_peak);
    Ok(BenchResult {
        bench: bench.name().into(),
        implementation: "vbpr",
        device: compute.description.clone(),
        batch_size: batch,
        updates_per_s: steps as f64 / secs,
        ms_per_update: secs * 1e3 / steps as f64,
        peak_rss_mb: peak_rss_mb(),
        steps,
        batches,
        kernels: crate::device::cpu_kernels().name(),
        cpu: crate::device::cpu_model(),
        gflop_per_update: gflop,
        gflops: gflop.map(|g| g * steps as f64 / secs),
        peak_gflops: peak.map(|p| p.fma_gflops),
        gemm_peak_gflops: peak.map(|p| p.gemm_gflops),
    })
}

/// The D4RL half's updates at halfcheetah's shapes (17-d states, 6-d actions): batches drawn
/// uniformly from a synthetic table of 100k transitions, as a state training loop draws them.
fn measure_state(
    bench: Bench,
    device: DeviceChoice,
    batch: usize,
    warmup: u64,
    steps: u64,
) -> Result<BenchResult> {
    use crate::agent::state::StateBatch;
    use crate::data::tensors::matrix;
    use crate::objective::bpr_state::{BprState, BprStateNets};
    use crate::train::state::StateAlgo;
    use rand::Rng;
    let compute = select_device(device)?;
    let dev = compute.device.clone().autodiff();
    dev.seed(0);
    let (n, sd, ad) = (100_000usize, 17usize, 6usize);
    let row = 2 * sd + ad + 2;
    let mut rng = rng_for(0, stream::INIT, 1);
    let table: Vec<f32> = (0..n * row).map(|_| rng.random_range(-1.0..1.0)).collect();
    let draw = move |u: u64, dev: &burn::tensor::Device| {
        let mut rng = rng_for(0, stream::TRAIN_STEP, u);
        let (mut st, mut ac, mut rw, mut nx, mut nd) = (
            Vec::with_capacity(batch * sd),
            Vec::with_capacity(batch * ad),
            Vec::with_capacity(batch),
            Vec::with_capacity(batch * sd),
            Vec::with_capacity(batch),
        );
        for _ in 0..batch {
            let r = &table[rng.random_range(0..n) * row..][..row];
            st.extend_from_slice(&r[..sd]);
            ac.extend_from_slice(&r[sd..sd + ad]);
            rw.push(r[sd + ad]);
            nx.extend_from_slice(&r[sd + ad + 1..2 * sd + ad + 1]);
            nd.push(1.0);
        }
        let b = StateBatch {
            state: matrix(&st, batch, sd, dev),
            action: matrix(&ac, batch, ad, dev),
            reward: matrix(&rw, batch, 1, dev),
            next_state: matrix(&nx, batch, sd, dev),
            not_done: matrix(&nd, batch, 1, dev),
        };
        (b, rng)
    };
    reset_peak_rss();
    let step: Box<dyn FnMut(u64)> = if bench == Bench::BprState {
        let shape = crate::objective::StateShape {
            obs_dim: sd,
            action_dim: ad,
            hidden: 256,
            feature_dim: 256,
            arch: crate::model::state_encoder::StateEncoderArch::Td3bc,
        };
        let nets = BprStateNets::new(shape, &mut rng, &dev);
        let mut bpr = BprState::new(nets, 3e-4);
        let mut optim = crate::objective::bpr_state::state_adam();
        let dev = dev.clone();
        Box::new(move |u: u64| {
            let (b, _) = draw(u, &dev);
            std::hint::black_box(bpr.step(b.state, b.action, &mut optim));
        })
    } else {
        // The backbone as the training loop drives it (its shipped settings: CQL without a
        // cloning phase, EDAC with N = 10, η = 5), its noise drawn after the batch.
        let algo = match bench {
            Bench::CqlState => StateAlgo::Cql,
            Bench::EdacState => StateAlgo::Edac,
            _ => StateAlgo::Td3bc,
        };
        let cfg = crate::train::state::StateAgentConfig::load(None)?;
        let mut agent = crate::train::state::state_learner(algo, sd, ad, &cfg, &dev);
        let dev = dev.clone();
        Box::new(move |u: u64| {
            let (b, mut rng) = draw(u, &dev);
            std::hint::black_box(agent.step(&b, &mut rng, &dev).critic_loss);
        })
    };
    timed(bench, &compute, batch, "cpu", warmup, steps, step)
}

/// Rows/s and decoded MB/s of loading synthetic 84px HDF5 shards (each 2 episodes of 501 rows).
pub fn load_speed(shards: usize) -> Result<(f64, f64)> {
    let dir = std::env::temp_dir().join(format!("vbpr-bench-load-{}", std::process::id()));
    std::fs::create_dir_all(&dir)?;
    let spec = SyntheticSpec {
        shards,
        episodes_per_shard: 2,
        rows_per_episode: 501,
        ..Default::default()
    };
    let files = write_synthetic_dataset(&dir, &spec)?;
    let (_, report) = FrameStore::load(&files, ShardFormat::Hdf5, StoreOptions::default())?;
    std::fs::remove_dir_all(&dir).ok();
    Ok((
        report.rows as f64 / report.seconds,
        report.frame_bytes as f64 / 1e6 / report.seconds,
    ))
}

/// Agent steps/s of the env server (rendered 84×84, action repeat 2) for `task` under
/// `distraction`, and the protocol's round-trip time in µs.
pub fn env_steps_per_s(task: &str, distraction: &str, steps: usize) -> Result<(f64, f64)> {
    use crate::env::{Distraction, EnvServer, EnvSpec};
    let spec = EnvSpec::vd4rl(task, 0, Distraction::parse(distraction)?, None);
    let mut server = EnvServer::spawn(&spec)?;
    let t = Instant::now();
    for _ in 0..2000 {
        server.ping()?;
    }
    let ping_us = t.elapsed().as_secs_f64() / 2000.0 * 1e6;
    server.reset()?;
    let zero = vec![0.0f32; server.info.action_dim];
    let t = Instant::now();
    let mut done = 0;
    while done < steps {
        if server.step(&zero)?.last {
            server.reset()?;
        }
        done += 1;
    }
    let rate = steps as f64 / t.elapsed().as_secs_f64();
    server.close()?;
    Ok((rate, ping_us))
}

#[derive(Clone, Debug)]
pub struct BenchArgs {
    pub benches: Vec<Bench>,
    pub devices: Vec<DeviceChoice>,
    pub batch_sizes: Vec<usize>,
    pub warmup: u64,
    pub steps: u64,
    /// Synthetic shards for the load benchmark (0: skip it).
    pub load_shards: usize,
    /// dm_control tasks for the env-server benchmark (empty: skip it).
    pub env_tasks: Vec<String>,
    /// Rendered agent steps timed per task and distraction.
    pub env_steps: usize,
    /// On gpu: assemble batches on the CPU and upload them, instead of the GPU-resident store.
    pub cpu_batches: bool,
}

/// Run the requested benches, printing a table on stderr and JSON lines on stdout as they come.
pub fn run(args: &BenchArgs) -> Result<Vec<BenchResult>> {
    let mut results = Vec::new();
    let emit = |r: &BenchResult| -> Result<()> {
        let flops = match (r.gflop_per_update, r.gflops, r.peak_gflops) {
            (Some(g), Some(rate), Some(peak)) => {
                // Above the FMA loop's rate means the peak met a busy core: say so, not >100%.
                let busy = if rate > peak {
                    " (peak measured on a busy core?)"
                } else {
                    ""
                };
                format!(
                    "  {g:.3} GFLOP/upd, {rate:.0} GFLOP/s = {:.0}% of the measured peak{busy}",
                    100.0 * rate / peak
                )
            }
            (Some(g), Some(rate), None) => format!("  {g:.3} GFLOP/upd, {rate:.0} GFLOP/s"),
            _ => String::new(),
        };
        eprintln!(
            "{:<24} {:<26} batch {:>4}: {:>9.3} updates/s {:>9.1} ms  peak {:>7.0} MB  [{}]{flops}",
            r.bench,
            r.device,
            r.batch_size,
            r.updates_per_s,
            r.ms_per_update,
            r.peak_rss_mb,
            r.kernels
        );
        println!("{}", serde_json::to_string(r)?);
        Ok(())
    };
    if args.load_shards > 0 {
        let (rows, mb) = load_speed(args.load_shards)?;
        eprintln!("load: {rows:.0} rows/s, {mb:.1} MB/s of decoded frames");
        println!(
            "{}",
            serde_json::json!({"bench": "load", "impl": "vbpr", "rows_per_s": rows, "mb_per_s": mb})
        );
    }
    for task in &args.env_tasks {
        // Humanoid has no camera distraction in V-D4RL; time its colour distraction instead.
        let distracted = if task.starts_with("humanoid") {
            "train:easy:color"
        } else {
            "train:easy:color+camera"
        };
        for d in ["none", distracted] {
            let (rate, ping) = env_steps_per_s(task, d, args.env_steps)?;
            eprintln!("env {task:<16} {d:<26}: {rate:.1} steps/s (ping {ping:.1} µs)");
            println!(
                "{}",
                serde_json::json!({"bench": "env_step", "impl": "vbpr", "task": task,
                    "distraction": d, "steps_per_s": rate, "ping_us": ping})
            );
        }
    }
    for &device in &args.devices {
        for &bench in &args.benches {
            for &b in &args.batch_sizes {
                let r = measure(bench, device, b, args.warmup, args.steps, args.cpu_batches)?;
                emit(&r)?;
                results.push(r);
            }
        }
    }
    if results.iter().any(|r| r.peak_gflops.is_some()) {
        let p = crate::model::cpu_peak::measured_peak();
        eprintln!(
            "measured peak on {} thread(s), {} path: FMA loop {:.0} GFLOP/s, GEMM {side}x{side}x{side} {:.0} GFLOP/s ({:.0}% of the FMA loop)",
            p.threads,
            p.kernels.name(),
            p.fma_gflops,
            p.gemm_gflops,
            100.0 * p.gemm_gflops / p.fma_gflops,
            side = crate::model::cpu_peak::GEMM_SIDE,
        );
    }
    Ok(results)
}

/// vbpr's timing of a pretraining bench (by its JSON name), for Figure 4 (right); None for
/// another bench or implementation.
fn objective_timing(
    bench: &str,
    implementation: &str,
    batch_size: usize,
    device: &str,
    ms_per_update: f64,
) -> Option<crate::report::speed::ObjectiveTiming> {
    let objective = Bench::OBJECTIVES
        .iter()
        .find(|b| b.name() == bench)?
        .objective()?;
    (implementation == "vbpr").then(|| crate::report::speed::ObjectiveTiming {
        objective,
        batch_size,
        device: device.to_string(),
        ms_per_update,
    })
}

/// The pretraining benches' timings, for the BPR paper's Figure 4 (right)
/// (`report::speed::objectives_figure`).
pub fn objective_timings(results: &[BenchResult]) -> Vec<crate::report::speed::ObjectiveTiming> {
    results
        .iter()
        .filter_map(|r| {
            objective_timing(
                &r.bench,
                r.implementation,
                r.batch_size,
                &r.device,
                r.ms_per_update,
            )
        })
        .collect()
}

/// The same timings from a stored `vbpr bench` JSONL (other lines — load, env — skipped), to
/// redraw the figure without timing again.
pub fn read_objective_timings(
    path: &std::path::Path,
) -> Result<Vec<crate::report::speed::ObjectiveTiming>> {
    #[derive(serde::Deserialize)]
    struct Line {
        bench: String,
        #[serde(rename = "impl")]
        implementation: String,
        device: String,
        batch_size: usize,
        ms_per_update: f64,
    }
    Ok(crate::metrics::read_jsonl(path)?
        .into_iter()
        .filter_map(|v| serde_json::from_value::<Line>(v).ok())
        .filter_map(|l| {
            objective_timing(
                &l.bench,
                &l.implementation,
                l.batch_size,
                &l.device,
                l.ms_per_update,
            )
        })
        .collect())
}

/// One GEMM shape of vbpr's updates, timed on one thread.
#[derive(Clone, Debug, Serialize)]
pub struct GemmResult {
    pub bench: &'static str,
    /// What product of an update the shape is.
    pub shape: &'static str,
    pub rows: usize,
    pub n: usize,
    pub k: usize,
    /// A kernel path (`avx512`, `avx2`, `portable`) or `gemm-crate`.
    #[serde(rename = "impl")]
    pub implementation: String,
    pub gflops: f64,
    pub cpu: String,
}

/// One way of computing C += A·B into the given C.
type Product<'a> = Box<dyn Fn(&mut [f32]) + 'a>;

/// The products vbpr's updates are made of — conv layers' output rows and weight gradients, the
/// encoder's 39200→256 Linear, the heads' 1024-wide layers — each as C += A·B on one thread,
/// through every kernel path this CPU has and through the `gemm` crate on the same strided
/// views: what decides where a hand-written kernel stays (`model/cpu_gemm.rs`' header).
pub fn gemm_kernels(min_seconds: f64) -> Vec<GemmResult> {
    use crate::model::cpu_gemm::{gemm_acc_library, gemm_acc_on, Strided};
    use rand::{Rng, SeedableRng};
    // (name, rows, n, k, A transposed in memory)
    let shapes: [(&'static str, usize, usize, usize, bool); 7] = [
        (
            "conv0 output row (41 px × 32 ← 3·9 taps)",
            41,
            32,
            27,
            false,
        ),
        (
            "conv output row (37 px × 32 ← 3·32 taps)",
            37,
            32,
            96,
            false,
        ),
        ("conv weight grad (3·32 taps × 32, 37 px)", 96, 32, 37, true),
        (
            "encoder Linear b32 (32 × 256 ← 39200)",
            32,
            256,
            39200,
            false,
        ),
        ("encoder Linear dW (39200 × 256, b32)", 39200, 256, 32, true),
        (
            "head layer b256 (256 × 1024 ← 1024)",
            256,
            1024,
            1024,
            false,
        ),
        ("head layer b32 (32 × 1024 ← 1024)", 32, 1024, 1024, false),
    ];
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(0);
    let mut out = Vec::new();
    let cpu = crate::device::cpu_model();
    for (name, rows, n, k, transposed) in shapes {
        let a: Vec<f32> = (0..rows * k).map(|_| rng.random_range(-1.0..1.0)).collect();
        let b: Vec<f32> = (0..k * n).map(|_| rng.random_range(-1.0..1.0)).collect();
        let b = b.as_slice();
        let mut c = vec![0f32; rows * n];
        let view = Strided::matrix(&a, rows, k, transposed);
        let mut impls: Vec<(String, Product)> = crate::device::CpuKernels::supported()
            .into_iter()
            .map(|p| {
                let f: Product =
                    Box::new(move |c: &mut [f32]| gemm_acc_on(p, c, n, view, b, n, rows, n, k));
                (p.name().to_string(), f)
            })
            .collect();
        impls.push((
            "gemm-crate".into(),
            Box::new(move |c: &mut [f32]| gemm_acc_library(c, n, view, b, n, rows, n, k)),
        ));
        for (label, f) in &impls {
            f(&mut c);
            let (mut calls, t0) = (0u64, Instant::now());
            while calls < 3 || t0.elapsed().as_secs_f64() < min_seconds {
                f(&mut c);
                calls += 1;
            }
            let secs = t0.elapsed().as_secs_f64();
            std::hint::black_box(&c);
            out.push(GemmResult {
                bench: "gemm",
                shape: name,
                rows,
                n,
                k,
                implementation: label.clone(),
                gflops: 2.0 * (rows * n * k) as f64 * calls as f64 / secs / 1e9,
                cpu: cpu.clone(),
            });
        }
    }
    out
}

/// `gemm_kernels`, printed as a table on stderr and JSON lines on stdout.
pub fn run_gemm(min_seconds: f64) -> Result<Vec<GemmResult>> {
    let results = gemm_kernels(min_seconds);
    for r in &results {
        eprintln!(
            "{:<44} {:>6}×{:<5}×{:>6}  {:<11} {:>7.1} GFLOP/s",
            r.shape, r.rows, r.n, r.k, r.implementation, r.gflops
        );
        println!("{}", serde_json::to_string(r)?);
    }
    Ok(results)
}
