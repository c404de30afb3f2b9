//! `vbpr sweep`: the sweep engine (`crate::sweep`) behind typed flags, and the spelling of
//! its runs as `vbpr pretrain` / `vbpr train` commands.

use super::args::{DataArgs, EvalOpts, RunArgs, SizeArgs};
use super::pretrain::PretrainCmd;
use super::train::{Cotrain, TrainCmd};
use crate::model::Layout;
use crate::objective::Objective;
use crate::sweep::{
    Encoding, PretrainRun, RunPlace, SlurmProfile, SlurmTarget, Spelling, SweepConfig, SweepRun,
    TrainRun,
};
use anyhow::{Context, Result};
use clap::Args;
use std::path::{Path, PathBuf};

/// What `--emit` writes instead of running.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum Emit {
    /// sbatch arrays with the same commands.
    Slurm,
}

/// How `--status` prints.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum StatusFormat {
    /// A count per state, then one line per run.
    Text,
    /// One JSON object per run (dataset, run, out, state, detail, checkpoint).
    Json,
}

/// Run a grid of datasets × methods × seeds (e.g. configs/sweep-distractions.json; the D4RL
/// half on state: configs/sweep-d4rl-state-paper.json), resumable; or emit it as SLURM arrays
/// (`--emit slurm`), or say what became of each run (`--status DIR`).
#[derive(Args, Clone, Debug, PartialEq)]
pub struct SweepCmd {
    #[arg(long, required_unless_present_any = ["status", "submit"])]
    pub config: Option<PathBuf>,
    /// Runs at once.
    #[arg(long, default_value_t = 1)]
    pub jobs: usize,
    /// Output directory (default runs/sweeps/<name>).
    #[arg(long)]
    pub out: Option<PathBuf>,
    #[arg(long, value_enum)]
    pub emit: Option<Emit>,
    /// With --emit slurm: what each job asks for (partition, account, qos, time, CPUs, memory,
    /// GRES, extra #SBATCH lines; pretraining and agent runs apart), e.g.
    /// configs/slurm-cpu.json or configs/slurm-gpu.json.
    #[arg(long, requires = "emit")]
    pub slurm_profile: Option<PathBuf>,
    /// With --emit slurm: the vbpr binary the jobs run (default: this one).
    #[arg(long, requires = "emit")]
    pub program: Option<PathBuf>,
    /// Say what became of every run of the sweep in DIR (finished, running, interrupted,
    /// failed with its error line, not started), read from the run folders.
    #[arg(long, value_name = "DIR", conflicts_with_all = ["config", "emit"])]
    pub status: Option<PathBuf>,
    #[arg(long, value_enum, default_value_t = StatusFormat::Text, requires = "status")]
    pub format: StatusFormat,
    /// Submit what is left of a sweep emitted with `--emit slurm` (DIR: its `slurm/` folder;
    /// what the emitted `submit.sh` runs): the runs neither finished nor queued, each agent run
    /// after its own pretraining; non-zero exit when any sbatch fails.
    #[arg(long, value_name = "DIR", conflicts_with_all = ["config", "emit", "status"])]
    pub submit: Option<PathBuf>,
    /// Go on although the sweep's run settings changed since its runs were made (finished runs
    /// keep their results; unfinished ones resume under the new settings); recorded in
    /// forced.jsonl.
    #[arg(long)]
    pub force: bool,
    #[arg(long)]
    pub quiet: bool,
}

/// Sweep runs spelled as the `vbpr` commands of this CLI.
pub struct Commands;

fn run_args(p: &RunPlace) -> RunArgs {
    RunArgs {
        seed: Some(p.seed),
        device: p.device,
        out: Some(p.out.clone()),
        resume: true,
        force: p.force,
        quiet: true,
    }
}

fn data_args(p: &RunPlace) -> DataArgs {
    DataArgs {
        dataset: p.dataset.clone(),
        data_dir: p.data_dir.clone(),
        // Runs inherit the sweep's $VBPR_MAX_MEMORY.
        max_memory: None,
    }
}

fn size_args(p: &RunPlace) -> SizeArgs {
    SizeArgs {
        config: p.config.clone(),
        budget: p.budget,
        ..SizeArgs::default()
    }
}

impl Spelling for Commands {
    fn pretrain(&self, run: &PretrainRun) -> Vec<String> {
        let p = run.pretraining;
        PretrainCmd {
            data: data_args(&run.place),
            obs: (run.place.obs == crate::data::ObsKind::State).then_some(run.place.obs),
            size: size_args(&run.place),
            lr: None,
            layout: (p.layout != Layout::Paper).then_some(p.layout),
            objective: (p.objective != Objective::Bpr).then_some(p.objective),
            for_backbone: p.paired,
            run: run_args(&run.place),
        }
        .argv()
    }

    fn train(&self, run: &TrainRun) -> Vec<String> {
        TrainCmd {
            algo: run.method.algo.into(),
            obs: (run.place.obs == crate::data::ObsKind::State).then_some(run.place.obs),
            data: data_args(&run.place),
            encoder: run.encoder.clone(),
            freeze: None,
            cotrain: (run.method.encoding == Encoding::Cotrain).then_some(Cotrain::Bpr),
            size: size_args(&run.place),
            no_augment: false,
            task: None,
            eval: EvalOpts {
                eval_every: None,
                eval_episodes: None,
                eval_distraction: (!run.eval_modes.is_empty()).then(|| run.eval_modes.clone()),
                eval_max_steps: None,
                eval_workers: run.eval_workers,
                backgrounds: run.backgrounds.clone(),
            },
            run: run_args(&run.place),
        }
        .argv()
    }
}

/// The grid of `cfg` in `out` as `vbpr` commands (without `--force`).
pub fn expand(cfg: &SweepConfig, out: &Path) -> Result<Vec<SweepRun>> {
    crate::sweep::expand(cfg, out, false, &Commands)
}

/// `path` made absolute against the current folder.
fn absolute(path: &Path) -> Result<PathBuf> {
    std::path::absolute(path).with_context(|| format!("{}: cannot make absolute", path.display()))
}

impl SweepCmd {
    pub fn run(&self) -> Result<()> {
        if let Some(dir) = &self.status {
            return self.print_status(dir);
        }
        if let Some(dir) = &self.submit {
            crate::sweep::submit::submit(dir)?;
            return Ok(());
        }
        let config = self.config.as_ref().expect("clap: --config or --status");
        let mut cfg: SweepConfig = crate::config::load_json(config)?;
        let mut out = self
            .out
            .clone()
            .unwrap_or_else(|| PathBuf::from("runs/sweeps").join(&cfg.name));
        if self.emit.is_some() {
            // The jobs run elsewhere: every path they are given is absolute.
            out = absolute(&out)?;
            cfg.data_dir = cfg.data_dir.as_deref().map(absolute).transpose()?;
            cfg.backgrounds = cfg.backgrounds.as_deref().map(absolute).transpose()?;
        }
        // One sweep process per output folder (each run also locks its own folder).
        let _lock = crate::checkpoint::lock_dir(&out)?;
        let runs = crate::sweep::plan(&cfg, &out, self.force, &Commands)?;
        match self.emit {
            Some(Emit::Slurm) => {
                let profile = match &self.slurm_profile {
                    Some(p) => SlurmProfile::load(p)?,
                    None => SlurmProfile::default(),
                };
                let program = match &self.program {
                    Some(p) => absolute(p)?,
                    None => std::env::current_exe()?,
                };
                let workdir = std::env::current_dir()?;
                let target = SlurmTarget {
                    program: &program,
                    workdir: &workdir,
                    profile: &profile,
                    name: &cfg.name,
                };
                let files = crate::sweep::emit_slurm(&runs, &out.join("slurm"), &target)?;
                println!(
                    "{} runs; submit what is left with: bash {}; then: {} sweep --status {}",
                    runs.len(),
                    files.last().expect("submit.sh").display(),
                    program.display(),
                    out.display()
                );
            }
            None => {
                let exe = std::env::current_exe()?;
                let (done, skipped) = crate::sweep::run_local(&runs, self.jobs, &exe, self.quiet)?;
                let obs = match crate::sweep::grid::sweep_obs(&cfg)? {
                    crate::data::ObsKind::Pixels => "",
                    crate::data::ObsKind::State => "--obs state ",
                };
                println!(
                    "sweep {}: {done} runs done now, {skipped} already finished; report with: vbpr report {obs}{}",
                    cfg.name,
                    out.display()
                );
            }
        }
        Ok(())
    }

    fn print_status(&self, dir: &Path) -> Result<()> {
        let runs = crate::sweep::listing::read_listing(dir)?;
        let statuses = crate::sweep::status::statuses(dir, &runs);
        match self.format {
            StatusFormat::Text => print!("{}", crate::sweep::status::table(&statuses)),
            StatusFormat::Json => {
                for s in &statuses {
                    println!("{}", serde_json::to_string(s)?);
                }
            }
        }
        Ok(())
    }
}
