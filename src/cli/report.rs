//! `vbpr report`.

use crate::report::table;
use anyhow::Result;
use clap::Args;
use std::path::PathBuf;

/// Output format of `vbpr report`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum ReportFormat {
    Md,
    Csv,
    Json,
}

/// Tables, aggregate statistics and learning curves of a sweep directory.
#[derive(Args, Clone, Debug, PartialEq)]
pub struct ReportCmd {
    pub sweep_dir: PathBuf,
    /// Printed, and written as report.<format> in the sweep directory.
    #[arg(long, value_enum, default_value_t = ReportFormat::Md)]
    pub format: ReportFormat,
    /// Write learning-curve PNGs here.
    #[arg(long)]
    pub plots: Option<PathBuf>,
}

impl ReportCmd {
    pub fn run(&self) -> Result<()> {
        let report = table::collect(&self.sweep_dir)?;
        let (text, ext) = match self.format {
            ReportFormat::Md => (table::markdown(&report), "md"),
            ReportFormat::Csv => (table::csv(&report), "csv"),
            ReportFormat::Json => (serde_json::to_string_pretty(&report)? + "\n", "json"),
        };
        print!("{text}");
        crate::metrics::write_atomic(
            &self.sweep_dir.join(format!("report.{ext}")),
            text.as_bytes(),
        )?;
        if let Some(dir) = &self.plots {
            let files = table::plots(&report, dir)?;
            eprintln!("{} plot(s) in {}", files.len(), dir.display());
        }
        Ok(())
    }
}
