//! `vbpr demo`.

use super::args::set;
use crate::demo::{DemoArgs, DemoSize};
use crate::device::DeviceChoice;
use anyhow::Result;
use clap::Args;
use std::path::PathBuf;

/// End-to-end run on a built-in default, no download: an ARS behaviour policy on cheetah_run
/// state → a rendered medium_expert dataset → BPR → DrQ+BC on the frozen encoder → evaluation
/// beside a random policy and the data (≈ 7 min on 2 cores). `--quick`: a 1-minute smoke.
#[derive(Args, Clone, Debug, PartialEq)]
pub struct DemoCmd {
    #[arg(long, default_value = "runs/demo")]
    pub out: PathBuf,
    #[arg(long, value_enum, default_value_t = DeviceChoice::Auto)]
    pub device: DeviceChoice,
    /// The smoke test: random-policy data, short episodes, a few updates (checks that every
    /// stage runs; nothing learns).
    #[arg(long)]
    pub quick: bool,
    /// ARS iterations (0: collect with a random policy).
    #[arg(long)]
    pub ars_iterations: Option<u64>,
    /// Episodes to collect, and agent steps per episode.
    #[arg(long)]
    pub episodes: Option<usize>,
    #[arg(long)]
    pub episode_steps: Option<usize>,
    #[arg(long)]
    pub bpr_steps: Option<u64>,
    #[arg(long)]
    pub agent_steps: Option<u64>,
    #[arg(long)]
    pub eval_episodes: Option<usize>,
    #[arg(long, default_value_t = 2)]
    pub workers: usize,
    #[arg(long)]
    pub backgrounds: Option<PathBuf>,
}

impl DemoCmd {
    pub fn size(&self) -> DemoSize {
        let mut s = if self.quick {
            DemoSize::quick()
        } else {
            DemoSize::full()
        };
        set(&mut s.ars_iterations, self.ars_iterations);
        set(&mut s.episodes, self.episodes);
        set(&mut s.episode_steps, self.episode_steps);
        set(&mut s.bpr_steps, self.bpr_steps);
        set(&mut s.agent_steps, self.agent_steps);
        set(&mut s.eval_episodes, self.eval_episodes);
        s
    }

    pub fn run(&self) -> Result<()> {
        let args = DemoArgs {
            out: self.out.clone(),
            device: self.device,
            size: self.size(),
            workers: self.workers,
            backgrounds: crate::env::distraction::backgrounds_dir(self.backgrounds.clone()),
        };
        let summary = crate::demo::run(&args)?;
        print!("{}", crate::demo::markdown(&summary));
        println!(
            "results in {} (summary.md, summary.json, demo.png)",
            self.out.display()
        );
        Ok(())
    }
}
