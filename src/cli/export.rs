//! `vbpr export`.

use anyhow::Result;
use clap::Args;
use std::path::PathBuf;

/// What `vbpr export` writes.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum ExportFormat {
    /// safetensors with PyTorch's parameter names and layouts (python/vbpr_torch.py loads it).
    Safetensors,
}

/// Export a pretrained encoder (pixel or state) or a trained state policy for PyTorch.
#[derive(Args, Clone, Debug, PartialEq)]
pub struct ExportCmd {
    /// A `vbpr pretrain` run, a `vbpr pretrain --obs state` run or a `vbpr train --obs state` run.
    pub run: PathBuf,
    #[arg(long, value_enum, default_value_t = ExportFormat::Safetensors)]
    pub format: ExportFormat,
    #[arg(long)]
    pub out: PathBuf,
}

impl ExportCmd {
    pub fn run(&self) -> Result<()> {
        let kind = crate::export::export(&self.run, &self.out)?;
        println!(
            "{kind} of {} in {} (load it with python/vbpr_torch.py)",
            self.run.display(),
            self.out.display()
        );
        Ok(())
    }
}
