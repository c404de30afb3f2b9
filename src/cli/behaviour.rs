//! `vbpr behaviour train`.

use super::args::set;
use crate::behaviour::{ars, sac};
use crate::device::DeviceChoice;
use anyhow::Result;
use clap::{Args, Subcommand};
use std::path::PathBuf;

#[derive(Subcommand, Clone, Debug, PartialEq)]
pub enum BehaviourCommand {
    /// Train a behaviour policy (ARS or SAC) on state through the env server; no rendering.
    Train(BehaviourTrainCmd),
    /// D4RL's recipe on a SAC run in a Gymnasium environment: expert, medium, medium-expert and
    /// medium-replay datasets as D4RL HDF5 files with cards.
    D4rl(BehaviourD4rlCmd),
}

#[derive(Args, Clone, Debug, PartialEq)]
pub struct BehaviourD4rlCmd {
    /// A finished `vbpr behaviour train --algo sac --task HalfCheetah-v5` run.
    #[arg(long)]
    pub run: PathBuf,
    /// Where the HDF5 files go (e.g. the data root, where `--dataset` names resolve); with
    /// `--format minari` the Minari root (e.g. $MINARI_DATASETS_PATH).
    #[arg(long)]
    pub out: PathBuf,
    /// D4RL HDF5 files, or Minari datasets `vbpr/<env>/<level>-v5`.
    #[arg(long, value_enum, default_value_t = crate::behaviour::d4rl::DatasetFormat::D4rl)]
    pub format: crate::behaviour::d4rl::DatasetFormat,
    /// Transitions in each of expert and medium, as D4RL counts them: episodes until this many,
    /// the last one cut (medium-expert holds both).
    #[arg(long, default_value_t = crate::behaviour::d4rl::D4RL_SAMPLES)]
    pub samples: usize,
    /// Whole episodes of each of expert and medium instead of --samples (HalfCheetah: 1000
    /// transitions each).
    #[arg(long)]
    pub episodes: Option<usize>,
    /// Gaussian noise on the policy's mean action (D4RL sampled from SAC's own Gaussian).
    #[arg(long, default_value_t = 0.1)]
    pub noise: f64,
    /// The expert: the run's final policy (D4RL's) or its best evaluated checkpoint (for a run
    /// whose last evaluation fell into a dip).
    #[arg(long, value_enum, default_value_t = crate::behaviour::d4rl::ExpertPolicy::Final)]
    pub expert: crate::behaviour::d4rl::ExpertPolicy,
    /// The medium checkpoint: the one whose evaluation is nearest `d4rl` (D4RL's own medium
    /// data's level: halfcheetah 40, hopper 45, walker2d 60 normalised), `third` (a third of
    /// the expert's return, the rule before 2026-12-25) or a normalised score (e.g. 40).
    #[arg(long, default_value = "d4rl")]
    pub medium: crate::behaviour::d4rl::MediumLevel,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    #[arg(long, default_value_t = 2)]
    pub workers: usize,
    #[arg(long)]
    pub quiet: bool,
}

impl BehaviourD4rlCmd {
    pub fn run(&self) -> Result<()> {
        let cards = crate::behaviour::d4rl::generate(&crate::behaviour::d4rl::D4rlArgs {
            run: self.run.clone(),
            out: self.out.clone(),
            format: self.format,
            budget: match self.episodes {
                Some(e) => crate::behaviour::d4rl::DatasetBudget::Episodes(e),
                None => crate::behaviour::d4rl::DatasetBudget::Samples(self.samples),
            },
            noise: self.noise,
            expert: self.expert,
            medium: self.medium,
            seed: self.seed,
            workers: self.workers,
            quiet: self.quiet,
        })?;
        for c in cards {
            println!(
                "{}: {} transitions, {} episodes, return {:.1} (normalised {:.1}) in {}",
                c.name,
                c.transitions,
                c.episodes,
                c.return_mean,
                c.normalized_score_mean.unwrap_or(f64::NAN),
                self.out.join(&c.file).display()
            );
        }
        Ok(())
    }
}

/// Which behaviour learner.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum BehaviourAlgo {
    /// Augmented Random Search: a linear policy, fits a 2-core CPU.
    Ars,
    /// SAC, V-D4RL's generator: MLP policy; a GPU or long runs.
    Sac,
}

#[derive(Args, Clone, Debug, PartialEq)]
pub struct BehaviourTrainCmd {
    #[arg(long)]
    pub task: String,
    #[arg(long, value_enum, default_value_t = BehaviourAlgo::Ars)]
    pub algo: BehaviourAlgo,
    /// ARS iterations, or SAC agent steps.
    #[arg(long)]
    pub budget: Option<u64>,
    /// JSON config overriding configs/ars.json or configs/sac.json.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// SAC's compute device (its MLPs are small: cpu is often fastest).
    #[arg(long, value_enum, default_value_t = DeviceChoice::Cpu)]
    pub device: DeviceChoice,
    #[arg(long)]
    pub workers: Option<usize>,
    #[arg(long)]
    pub seed: Option<u64>,
    #[arg(long)]
    pub out: PathBuf,
    #[arg(long)]
    pub resume: bool,
    /// With --resume: continue even if the configuration differs from the checkpoint's (the
    /// differences are recorded in config.json).
    #[arg(long, requires = "resume")]
    pub force: bool,
    #[arg(long)]
    pub quiet: bool,
}

impl BehaviourCommand {
    pub fn run(&self) -> Result<()> {
        match self {
            Self::Train(cmd) => cmd.run(),
            Self::D4rl(cmd) => cmd.run(),
        }
    }
}

impl BehaviourTrainCmd {
    pub fn run(&self) -> Result<()> {
        let lines = match self.algo {
            BehaviourAlgo::Ars => {
                let mut cfg = ars::ArsConfig::load(self.config.as_deref())?;
                set(&mut cfg.iterations, self.budget);
                set(&mut cfg.workers, self.workers);
                set(&mut cfg.seed, self.seed);
                ars::train(&ars::ArsArgs {
                    task: self.task.clone(),
                    config: cfg,
                    out: self.out.clone(),
                    resume: self.resume,
                    force: self.force,
                    quiet: self.quiet,
                })?
            }
            BehaviourAlgo::Sac => {
                let mut cfg = sac::SacConfig::load(self.config.as_deref())?;
                set(&mut cfg.steps, self.budget);
                set(&mut cfg.workers, self.workers);
                set(&mut cfg.seed, self.seed);
                sac::train(&sac::SacArgs {
                    task: self.task.clone(),
                    config: cfg,
                    device: self.device,
                    out: self.out.clone(),
                    resume: self.resume,
                    force: self.force,
                    quiet: self.quiet,
                })?
            }
        };
        if let Some(last) = lines.iter().rev().find(|l| l.eval_return.is_some()) {
            println!(
                "{} on {}: iteration {} eval return {:.1} after {} agent steps, {:.0} s",
                match self.algo {
                    BehaviourAlgo::Ars => "ars",
                    BehaviourAlgo::Sac => "sac",
                },
                self.task,
                last.iteration,
                last.eval_return.unwrap_or(f64::NAN),
                last.agent_steps,
                last.wall_s
            );
        }
        if let Some(p) = crate::behaviour::final_policy_file(&self.out) {
            println!("policy in {}", p.display());
        }
        Ok(())
    }
}
