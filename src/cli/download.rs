//! `vbpr download`.

use crate::data::download::{self, FetchOptions, Outcome};
use anyhow::Result;
use clap::Args;
use std::path::PathBuf;

/// Download a dataset by the name the other commands take (this version: D4RL's gym MuJoCo v2
/// files), resumable, into the folder they look in.
#[derive(Args, Clone, Debug, PartialEq)]
pub struct DownloadCmd {
    /// A D4RL name, e.g. `halfcheetah-medium-expert-v2`.
    #[arg(long, required_unless_present = "list")]
    pub dataset: Option<String>,
    /// Where the file goes (default `$D4RL_DATASET_DIR`, else `~/.d4rl/datasets`).
    #[arg(long)]
    pub data_dir: Option<PathBuf>,
    /// Say what would be fetched from where, and fetch nothing.
    #[arg(long)]
    pub dry_run: bool,
    /// List the names this version downloads.
    #[arg(long)]
    pub list: bool,
    #[arg(long)]
    pub quiet: bool,
}

impl DownloadCmd {
    pub fn run(&self) -> Result<()> {
        if self.list {
            for name in download::d4rl_names() {
                println!("{name}");
            }
            return Ok(());
        }
        let name = self.dataset.as_deref().unwrap_or_default();
        let files = download::plan(name, self.data_dir.as_deref(), &download::d4rl_base_url())?;
        let opts = FetchOptions::from_env(self.quiet)?;
        for file in &files {
            if self.dry_run {
                println!("{} -> {}", file.url, file.dest.display());
                continue;
            }
            match download::fetch(file, &opts)? {
                Outcome::Present => println!("{}: complete already", file.dest.display()),
                Outcome::Fetched {
                    bytes,
                    resumed_from,
                } if resumed_from > 0 => println!(
                    "{}: {bytes} bytes (resumed after {resumed_from})",
                    file.dest.display()
                ),
                Outcome::Fetched { bytes, .. } => {
                    println!("{}: {bytes} bytes", file.dest.display())
                }
            }
        }
        Ok(())
    }
}
