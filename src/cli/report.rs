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

/// Tables, aggregate statistics and figures of a sweep directory. Conventions: "±" in the
/// tables is the population standard deviation over seeds (numpy's default, ddof = 0); the
/// aggregate statistics count one score per run and eval mode (a seed evaluated on none,
/// train and test gives three scores), as rliable does with tasks.
#[derive(Args, Clone, Debug, PartialEq)]
pub struct ReportCmd {
    pub sweep_dir: PathBuf,
    /// `state`: the D4RL half's runs under SWEEP_DIR (any depth) — Figure 1 and the summary
    /// table, as report.md, report.json and figures/. Default: state when SWEEP_DIR is a
    /// `vbpr sweep` of state backbones, else pixels.
    #[arg(long, value_enum)]
    pub obs: Option<super::data::ObsKind>,
    /// Printed, and written as report.<format> in the sweep directory.
    #[arg(long, value_enum, default_value_t = ReportFormat::Md)]
    pub format: ReportFormat,
    /// Write the figures (PNG) here; default with `--format md`: SWEEP_DIR/figures, embedded
    /// in report.md. Other formats draw figures only when this is given.
    #[arg(long)]
    pub plots: Option<PathBuf>,
}

impl ReportCmd {
    pub fn run(&self) -> Result<()> {
        let obs = match self.obs {
            Some(o) => o,
            None => crate::sweep::listing::listed_obs(&self.sweep_dir)?,
        };
        if obs == super::data::ObsKind::State {
            print!("{}", crate::report::state::report(&self.sweep_dir)?);
            return Ok(());
        }
        let report = table::collect(&self.sweep_dir)?;
        let plots_dir = match (&self.plots, self.format) {
            (Some(d), _) => Some(d.clone()),
            (None, ReportFormat::Md) => Some(self.sweep_dir.join("figures")),
            (None, _) => None,
        };
        let figures = match &plots_dir {
            Some(d) => table::plots(&report, d)?,
            None => Vec::new(),
        };
        let (text, ext) = match self.format {
            ReportFormat::Md => (
                table::markdown_with_figures(&report, &figures, &self.sweep_dir),
                "md",
            ),
            ReportFormat::Csv => (table::csv(&report), "csv"),
            ReportFormat::Json => (serde_json::to_string_pretty(&report)? + "\n", "json"),
        };
        print!("{text}");
        crate::metrics::write_atomic(
            &self.sweep_dir.join(format!("report.{ext}")),
            text.as_bytes(),
        )?;
        if let Some(dir) = &plots_dir {
            eprintln!("{} figure(s) in {}", figures.len(), dir.display());
        }
        Ok(())
    }
}

/// Draw a run's own curves (loss, Q, ζ/srank, evaluation returns) into RUN_DIR/plots/.
#[derive(Args, Clone, Debug, PartialEq)]
pub struct PlotCmd {
    /// A `vbpr pretrain`, `vbpr train` or `vbpr behaviour train` output directory.
    pub run_dir: PathBuf,
}

impl PlotCmd {
    pub fn run(&self) -> Result<()> {
        for f in crate::report::run_plot::plot_run(&self.run_dir)? {
            println!("{}", f.path.display());
        }
        Ok(())
    }
}
