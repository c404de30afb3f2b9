//! `vbpr bench`: the speed figures that matter for BPR pretraining — updates/s at a given batch
//! size on each device, and how fast a dataset loads — printed as a table and as JSON lines.

use crate::data::tensors;
use crate::data::{names::ShardFormat, sample_shifts, FrameStore, Frames, StoreOptions};
use crate::device::{select_device, DeviceChoice};
use crate::model::{BprModel, EncoderConfig};
use crate::objective::bpr_loss;
use crate::rng::{rng_for, stream};
use crate::synthetic::{write_synthetic_dataset, SyntheticSpec};
use anyhow::Result;
use burn::optim::{AdamConfig, GradientsParams};
use serde::Serialize;
use std::time::Instant;

#[derive(Clone, Debug)]
pub struct BenchArgs {
    pub devices: Vec<DeviceChoice>,
    pub batch_sizes: Vec<usize>,
    pub warmup: u64,
    pub steps: u64,
    /// Synthetic shards for the load benchmark (each 2 episodes of 501 rows).
    pub load_shards: usize,
    /// dm_control tasks for the env-server benchmark (empty: skip it).
    pub env_tasks: Vec<String>,
    /// Rendered agent steps timed per task and distraction.
    pub env_steps: usize,
    /// Skip the BPR update benchmark.
    pub skip_bpr: bool,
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

#[derive(Clone, Debug, Serialize)]
pub struct BenchResult {
    pub bench: String,
    pub device: String,
    pub batch_size: usize,
    pub value: f64,
    pub unit: String,
}

/// Time BPR updates (batch building, augmentation, forward, backward, Adam) on `device`.
pub fn bpr_updates_per_s(
    store: &FrameStore,
    device: DeviceChoice,
    batch: usize,
    warmup: u64,
    steps: u64,
) -> Result<BenchResult> {
    let compute = select_device(device)?;
    let dev = compute.device.clone().autodiff();
    let cfg = EncoderConfig {
        image_size: store.image_size(),
        in_channels: store.obs_channels(),
        conv_channels: 32,
        feature_dim: 256,
    };
    let mut model = BprModel::new(
        &cfg,
        256,
        store.action_dim(),
        &mut rng_for(0, stream::INIT, 0),
        &dev,
    );
    let mut optim = AdamConfig::new().init();
    let mut t0 = Instant::now();
    for step in 0..warmup + steps {
        if step == warmup {
            dev.sync().ok();
            t0 = Instant::now();
        }
        let mut rng = rng_for(0, stream::TRAIN_STEP, step);
        let ids = store.sample_ids(&mut rng, batch);
        let shifts = sample_shifts(&mut rng, batch, 4);
        let b = store.batch(&ids, Some((&shifts, &shifts)), 4, Frames::Obs);
        let obs = tensors::obs(&b, store.obs_channels(), store.image_size(), &dev);
        let action = tensors::matrix(&b.action, batch, store.action_dim(), &dev);
        let loss = bpr_loss(model.forward(obs), action);
        let _ = loss.clone().into_scalar::<f32>();
        let grads = GradientsParams::from_grads(loss.backward(), &model);
        model = optim.step(3e-4, model, grads);
    }
    dev.sync().ok();
    Ok(BenchResult {
        bench: "bpr_update".into(),
        device: compute.description,
        batch_size: batch,
        value: steps as f64 / t0.elapsed().as_secs_f64(),
        unit: "updates/s".into(),
    })
}

pub fn run(args: &BenchArgs) -> Result<Vec<BenchResult>> {
    let dir = tempfile_dir()?;
    let spec = SyntheticSpec {
        shards: args.load_shards,
        episodes_per_shard: 2,
        rows_per_episode: 501,
        ..Default::default()
    };
    let files = write_synthetic_dataset(&dir, &spec)?;
    let (store, report) = FrameStore::load(&files, ShardFormat::Hdf5, StoreOptions::default())?;
    let mut results = vec![
        BenchResult {
            bench: "load".into(),
            device: "cpu".into(),
            batch_size: 0,
            value: report.rows as f64 / report.seconds,
            unit: "rows/s".into(),
        },
        BenchResult {
            bench: "load".into(),
            device: "cpu".into(),
            batch_size: 0,
            value: report.frame_bytes as f64 / 1e6 / report.seconds,
            unit: "MB/s (decoded frames)".into(),
        },
    ];
    eprintln!("{report}");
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
            results.push(BenchResult {
                bench: format!("env_step {task}"),
                device: d.to_string(),
                batch_size: 0,
                value: rate,
                unit: "agent steps/s (rendered)".into(),
            });
            results.push(BenchResult {
                bench: format!("env_ping {task}"),
                device: d.to_string(),
                batch_size: 0,
                value: ping,
                unit: "µs round trip".into(),
            });
        }
    }
    let devices = if args.skip_bpr {
        Vec::new()
    } else {
        args.devices.clone()
    };
    for &device in &devices {
        for &b in &args.batch_sizes {
            let r = bpr_updates_per_s(&store, device, b, args.warmup, args.steps)?;
            eprintln!(
                "{:<12} {:<40} batch {:>4}: {:.3} {}",
                r.bench, r.device, r.batch_size, r.value, r.unit
            );
            results.push(r);
        }
    }
    std::fs::remove_dir_all(&dir).ok();
    println!(
        "{:<12} {:<44} {:>6} {:>12}  unit",
        "bench", "device", "batch", "value"
    );
    for r in &results {
        println!(
            "{:<12} {:<44} {:>6} {:>12.3}  {}",
            r.bench, r.device, r.batch_size, r.value, r.unit
        );
    }
    for r in &results {
        println!("{}", serde_json::to_string(r)?);
    }
    Ok(results)
}

fn tempfile_dir() -> Result<std::path::PathBuf> {
    let dir = std::env::temp_dir().join(format!("vbpr-bench-{}", std::process::id()));
    std::fs::create_dir_all(&dir)?;
    Ok(dir)
}
