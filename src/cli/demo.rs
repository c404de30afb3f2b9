//! `vbpr demo`.

use crate::device::DeviceChoice;
use anyhow::Result;
use clap::Args;
use std::path::PathBuf;

/// End-to-end run on a built-in default: dm_control data → BPR → DrQ+BC → evaluation.
#[derive(Args, Clone, Debug, PartialEq)]
pub struct DemoCmd {
    #[arg(long, default_value = "runs/demo")]
    pub out: PathBuf,
    #[arg(long, value_enum, default_value_t = DeviceChoice::Auto)]
    pub device: DeviceChoice,
    /// Random-policy episodes to collect, and agent steps per episode.
    #[arg(long, default_value_t = 6)]
    pub episodes: usize,
    #[arg(long, default_value_t = 100)]
    pub episode_steps: usize,
    #[arg(long, default_value_t = 100)]
    pub bpr_steps: u64,
    #[arg(long, default_value_t = 200)]
    pub agent_steps: u64,
    #[arg(long, default_value_t = 3)]
    pub eval_episodes: usize,
    #[arg(long, default_value_t = 2)]
    pub workers: usize,
    #[arg(long)]
    pub backgrounds: Option<PathBuf>,
}

impl DemoCmd {
    pub fn run(&self) -> Result<()> {
        let args = crate::demo::DemoArgs {
            out: self.out.clone(),
            device: self.device,
            episodes: self.episodes,
            episode_steps: self.episode_steps,
            bpr_steps: self.bpr_steps,
            agent_steps: self.agent_steps,
            eval_episodes: self.eval_episodes,
            workers: self.workers,
            backgrounds: crate::env::distraction::backgrounds_dir(self.backgrounds.clone()),
        };
        print!("{}", crate::demo::run(&args)?);
        Ok(())
    }
}
