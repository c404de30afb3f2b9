//! `vbpr eval`.

use crate::env::distraction::backgrounds_dir;
use crate::env::Distraction;
use crate::eval::eval::{run_eval, summary_table, EvalArgs};
use crate::eval::PolicySpec;
use anyhow::Result;
use clap::Args;
use std::path::PathBuf;

/// Evaluate a policy in dm_control, clean and under distractions.
#[derive(Args, Clone, Debug, PartialEq)]
pub struct EvalCmd {
    #[arg(long)]
    pub task: String,
    /// random, zero, a `vbpr train` run directory, or a behaviour run DIR[:checkpoint].
    #[arg(long)]
    pub policy: PolicySpec,
    #[arg(long, default_value_t = 10)]
    pub episodes: usize,
    /// Comma-separated: none, train:<level>, test:<level> (optionally :color+camera+background).
    #[arg(long, value_delimiter = ',', default_value = "none")]
    pub distraction: Vec<Distraction>,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    #[arg(long, default_value_t = 1)]
    pub workers: usize,
    /// JSONL output, one line per episode.
    #[arg(long)]
    pub out: PathBuf,
    #[arg(long, default_value_t = 500)]
    pub max_steps: usize,
    #[arg(long)]
    pub backgrounds: Option<PathBuf>,
    #[arg(long)]
    pub quiet: bool,
}

impl EvalCmd {
    pub fn run(&self) -> Result<()> {
        let args = EvalArgs {
            episodes: self.episodes,
            distractions: self.distraction.clone(),
            seed: self.seed,
            workers: self.workers,
            max_steps: self.max_steps,
            backgrounds: backgrounds_dir(self.backgrounds.clone()),
            quiet: self.quiet,
            ..EvalArgs::new(&self.task, self.policy.clone(), self.out.clone())
        };
        let results = run_eval(&args)?;
        print!("{}", summary_table(&results));
        println!("episodes in {}", self.out.display());
        Ok(())
    }
}
