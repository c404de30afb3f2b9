//! `vbpr download`.

use crate::data::download::{self, FetchOptions, Outcome, Source};
use anyhow::Result;
use clap::Args;
use std::path::PathBuf;

/// Download a dataset by the name the other commands take — a V-D4RL name, a D4RL name or a
/// Minari id — resumable and checked, into the folder they look in.
#[derive(Args, Clone, Debug, PartialEq)]
pub struct DownloadCmd {
    /// `cheetah_run_medium_expert` (V-D4RL, from the hub's `conglu/vd4rl`),
    /// `halfcheetah-medium-expert-v2` (D4RL) or `mujoco/halfcheetah/expert-v0` (Minari).
    #[arg(long, required_unless_present = "list")]
    pub dataset: Option<String>,
    /// Where the files go: V-D4RL's data root (default `$VBPR_DATA_DIR`, else `./vd4rl_data`),
    /// D4RL's folder (default `$D4RL_DATASET_DIR`, else `~/.d4rl/datasets`) or Minari's root
    /// (default `$MINARI_DATASETS_PATH`, else `~/.minari/datasets`).
    #[arg(long)]
    pub data_dir: Option<PathBuf>,
    /// List the files, their sizes and where they would go; fetch nothing.
    #[arg(long)]
    pub dry_run: bool,
    /// List the names a source has (all three when none is named).
    #[arg(long, value_enum)]
    pub list: Option<Option<Source>>,
    /// Files in flight at once.
    #[arg(long, default_value_t = 4)]
    pub jobs: usize,
    /// Check the checksums of files already on disk too (else their sizes).
    #[arg(long)]
    pub verify: bool,
    #[arg(long)]
    pub quiet: bool,
}

impl DownloadCmd {
    pub fn run(&self) -> Result<()> {
        if let Some(which) = self.list {
            if let Some(source) = which {
                for name in download::list(source)? {
                    println!("{name}");
                }
                return Ok(());
            }
            // Every source, D4RL's (known without a network) first; a host that cannot be
            // asked is reported and the others still listed.
            let mut failed = Vec::new();
            for source in [Source::D4rl, Source::VD4rl, Source::Minari] {
                match download::list(source) {
                    Ok(names) => names
                        .iter()
                        .for_each(|n| println!("{}\t{n}", source.name())),
                    Err(e) => {
                        eprintln!("warning: {}: {e:#}", source.name());
                        failed.push(source.name());
                    }
                }
            }
            if !failed.is_empty() {
                anyhow::bail!("could not list {}", failed.join(", "));
            }
            return Ok(());
        }
        let name = self.dataset.as_deref().unwrap_or_default();
        let plan = download::plan(name, self.data_dir.as_deref())?;
        if let Some(w) = &plan.warning {
            eprintln!("warning: {name}: {w}");
        }
        if self.dry_run {
            for file in &plan.files {
                let size = file
                    .size
                    .map(|s| format!("{s} bytes"))
                    .unwrap_or_else(|| "size not listed".into());
                println!("{} ({size}) -> {}", file.url, file.dest.display());
            }
            let total: u64 = plan.files.iter().filter_map(|f| f.size).sum();
            println!(
                "{name}: {} files, {total} bytes listed, into {}",
                plan.files.len(),
                plan.dataset_dir.display()
            );
            return Ok(());
        }
        let mut opts = FetchOptions::from_env(self.quiet, self.jobs)?;
        opts.verify_present = self.verify;
        let outcomes = download::fetch_all(&plan.files, &opts)?;
        let (mut fetched, mut present, mut bytes) = (0, 0, 0u64);
        for (file, outcome) in plan.files.iter().zip(&outcomes) {
            match outcome {
                Outcome::Present => {
                    present += 1;
                    println!("{}: complete already", file.dest.display());
                }
                Outcome::Fetched {
                    bytes: b,
                    resumed_from,
                } => {
                    fetched += 1;
                    bytes += b.saturating_sub(*resumed_from);
                    let resumed = if *resumed_from > 0 {
                        format!(" (resumed after {resumed_from})")
                    } else {
                        String::new()
                    };
                    println!("{}: {b} bytes{resumed}", file.dest.display());
                }
            }
        }
        println!(
            "{name}: {fetched} files fetched ({bytes} bytes), {present} complete already, in {}; \
             next: {}",
            plan.dataset_dir.display(),
            plan.next
        );
        Ok(())
    }
}
