//! `vbpr bench`.

use crate::bench::Bench;
use crate::device::DeviceChoice;
use anyhow::Result;
use clap::Args;

/// Speed figures as JSON lines: every update, batch assembly, dataset load, the env server.
#[derive(Args, Clone, Debug, PartialEq)]
pub struct BenchCmd {
    /// Comma-separated updates to time (default: every agent and BPR update, `Bench::UPDATES`;
    /// `--objectives` for the pretraining objectives).
    #[arg(long, value_enum, value_delimiter = ',')]
    pub benches: Option<Vec<Bench>>,
    /// Comma-separated: cpu, gpu.
    #[arg(long, value_enum, value_delimiter = ',', default_value = "cpu")]
    pub devices: Vec<DeviceChoice>,
    #[arg(long, value_delimiter = ',', default_value = "32,256")]
    pub batch_sizes: Vec<usize>,
    #[arg(long, default_value_t = 2)]
    pub warmup: u64,
    #[arg(long, default_value_t = 5)]
    pub steps: u64,
    /// Synthetic shards for the load benchmark (0 skips it).
    #[arg(long, default_value_t = 4)]
    pub load_shards: usize,
    /// Comma-separated dm_control tasks to time the env server on (e.g. cheetah_run,walker_walk).
    #[arg(long, value_delimiter = ',')]
    pub env_tasks: Vec<String>,
    #[arg(long, default_value_t = 100)]
    pub env_steps: usize,
    /// Time every pretraining objective (BPR and the paper's baselines) instead of --benches.
    #[arg(long)]
    pub objectives: bool,
    /// Draw the pretraining benches as the BPR paper's Figure 4 (right): hours per 100k updates.
    #[arg(long)]
    pub plot: Option<std::path::PathBuf>,
    /// With --plot: draw from this stored `vbpr bench --objectives` JSONL instead of timing.
    #[arg(long, requires = "plot")]
    pub plot_from: Option<std::path::PathBuf>,
    /// On gpu: assemble batches on the CPU and upload them (the path before the GPU-resident
    /// frame store), to measure what the store saves.
    #[arg(long)]
    pub cpu_batches: bool,
    /// Time vbpr's GEMM shapes on one thread through every CPU kernel path this machine has and
    /// through the `gemm` crate (GFLOP/s), instead of the updates.
    #[arg(long)]
    pub gemm: bool,
}

impl BenchCmd {
    pub fn run(&self) -> Result<()> {
        if self.gemm {
            crate::bench::run_gemm(0.5)?;
            return Ok(());
        }
        if let (Some(path), Some(from)) = (&self.plot, &self.plot_from) {
            let timings = crate::bench::read_objective_timings(from)?;
            crate::report::speed::objectives_figure(&timings, path)?;
            eprintln!("figure in {}", path.display());
            return Ok(());
        }
        let mut benches = match (self.objectives, &self.benches) {
            (true, _) => Bench::OBJECTIVES.to_vec(),
            (false, Some(b)) => b.clone(),
            (false, None) => Bench::UPDATES.to_vec(),
        };
        benches.dedup();
        let results = crate::bench::run(&crate::bench::BenchArgs {
            benches,
            devices: self.devices.clone(),
            batch_sizes: self.batch_sizes.clone(),
            warmup: self.warmup,
            steps: self.steps,
            load_shards: self.load_shards,
            env_tasks: self.env_tasks.clone(),
            env_steps: self.env_steps,
            cpu_batches: self.cpu_batches,
        })?;
        if let Some(path) = &self.plot {
            crate::report::speed::objectives_figure(
                &crate::bench::objective_timings(&results),
                path,
            )?;
            eprintln!("figure in {}", path.display());
        }
        Ok(())
    }
}
