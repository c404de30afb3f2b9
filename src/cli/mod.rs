//! The `vbpr` command line: typed flags (clap rejects bad values at parse time), one file per
//! command family, each turning its flags into the library's argument structs.

pub mod args;
pub mod behaviour;
pub mod bench;
pub mod data;
pub mod demo;
pub mod download;
pub mod eval;
pub mod export;
pub mod pretrain;
pub mod report;
pub mod sweep;
pub mod train;

use anyhow::Result;
use clap::{Parser, Subcommand};

#[derive(Parser, Clone, Debug, PartialEq)]
#[command(
    name = "vbpr",
    version,
    about = "Offline RL from pixels on V-D4RL: BPR pretraining, DrQ+BC / DrQ+CQL, dm_control evaluation"
)]
pub struct Cli {
    #[command(subcommand)]
    pub command: Command,
    /// Write no TensorBoard event files beside the JSONL results (same as
    /// $VBPR_NO_TENSORBOARD=1, which the runs a sweep starts inherit).
    #[arg(long, global = true)]
    pub no_tensorboard: bool,
}

#[derive(Subcommand, Clone, Debug, PartialEq)]
pub enum Command {
    Pretrain(pretrain::PretrainCmd),
    Train(train::TrainCmd),
    Sweep(sweep::SweepCmd),
    Report(report::ReportCmd),
    Plot(report::PlotCmd),
    Inspect(data::InspectCmd),
    Synth(data::SynthCmd),
    Convert(data::ConvertCmd),
    Demo(demo::DemoCmd),
    Collect(data::CollectCmd),
    /// Behaviour policies on proprioceptive state, for generating datasets.
    Behaviour {
        #[command(subcommand)]
        command: behaviour::BehaviourCommand,
    },
    Eval(eval::EvalCmd),
    Export(export::ExportCmd),
    Bench(bench::BenchCmd),
    Download(download::DownloadCmd),
}

pub fn run(cli: Cli) -> Result<()> {
    // A forced kernel path the CPU lacks is a one-line error here, before any work.
    crate::device::requested_cpu_kernels()?;
    match &cli.command {
        Command::Pretrain(c) => c.run(),
        Command::Train(c) => c.run(),
        Command::Sweep(c) => c.run(),
        Command::Report(c) => c.run(),
        Command::Plot(c) => c.run(),
        Command::Inspect(c) => c.run(),
        Command::Synth(c) => c.run(),
        Command::Convert(c) => c.run(),
        Command::Demo(c) => c.run(),
        Command::Collect(c) => c.run(),
        Command::Behaviour { command } => command.run(),
        Command::Eval(c) => c.run(),
        Command::Export(c) => c.run(),
        Command::Bench(c) => c.run(),
        Command::Download(c) => c.run(),
    }
}
