//! `vbpr pretrain`.

use super::args::{set, DataArgs, RunArgs, SizeArgs};
use super::data::ObsKind;
use crate::model::Layout;
use crate::objective::Objective;
use crate::train::state::{StateAlgo, StatePretrainConfig};
use crate::train::{pretrain, PretrainArgs, PretrainConfig, PretrainSummary};
use anyhow::{bail, Result};
use clap::Args;

/// Pretrain an encoder on a dataset with a representation objective (BPR by default).
#[derive(Args, Clone, Debug, PartialEq)]
pub struct PretrainCmd {
    #[command(flatten)]
    pub data: DataArgs,
    /// `state`: BPR on a D4RL/Minari state dataset (configs/pretrain-state.json).
    /// Default: what the dataset's name says (a D4RL name or Minari id is state), else pixels.
    #[arg(long, value_enum)]
    pub obs: Option<ObsKind>,
    #[command(flatten)]
    pub size: SizeArgs,
    #[arg(long)]
    pub lr: Option<f64>,
    /// Representation objective: BPR (default) or one of the BPR paper's baselines.
    #[arg(long, value_enum)]
    pub objective: Option<Objective>,
    /// Network layout: the paper's (predictor on the 256-d features) or the BPR release
    /// code's (predictor on the raw conv features; heads then keep their own trunks).
    #[arg(long, value_enum)]
    pub layout: Option<Layout>,
    /// On state: pretrain the encoder the authors pair with this backbone — td3bc (default:
    /// TD3+BC's encoder on normalised states, configs/pretrain-state.json), cql or edac (their
    /// rlkit encoder on raw states, configs/pretrain-state-cql.json / -edac.json).
    #[arg(long = "for", value_enum, value_name = "BACKBONE")]
    pub for_backbone: Option<StateAlgo>,
    #[command(flatten)]
    pub run: RunArgs,
}

impl PretrainCmd {
    /// The resolved settings: shipped defaults, then the config file, the budget and the flags.
    pub fn config(&self) -> Result<PretrainConfig> {
        if self.for_backbone.is_some() {
            bail!("--for picks a state encoder (td3bc, cql, edac); pixels have one encoder");
        }
        let mut cfg = PretrainConfig::load(self.size.config.as_deref())?;
        if let Some(b) = self.size.budget {
            cfg.steps = b.budget().bpr_steps;
        }
        set(&mut cfg.steps, self.size.steps);
        set(&mut cfg.batch_size, self.size.batch_size);
        set(&mut cfg.lr, self.lr);
        set(&mut cfg.layout, self.layout);
        set(&mut cfg.objective, self.objective);
        set(&mut cfg.seed, self.run.seed);
        Ok(cfg)
    }

    /// The resolved state-pretraining settings.
    pub fn state_config(&self) -> Result<StatePretrainConfig> {
        if self.layout.is_some() {
            bail!("--layout is for pixels (where BPR's predictor reads the encoder); on state there is one layout");
        }
        let backbone = self.for_backbone.unwrap_or(StateAlgo::Td3bc);
        let mut cfg = StatePretrainConfig::load_for(backbone, self.size.config.as_deref())?;
        if let Some(b) = self.size.budget {
            cfg.steps = b.budget().bpr_steps;
        }
        set(&mut cfg.steps, self.size.steps);
        set(&mut cfg.batch_size, self.size.batch_size);
        set(&mut cfg.lr, self.lr);
        set(&mut cfg.seed, self.run.seed);
        Ok(cfg)
    }

    fn run_state(&self) -> Result<()> {
        let cfg = self.state_config()?;
        let objective = self.objective.unwrap_or_default();
        // `bpr-0` for TD3+BC's encoder, `bpr-for-cql-0` for CQL's (the sweep's names too), so
        // that two pairings on one dataset do not share a folder.
        let name = match self.for_backbone {
            Some(b) if b != StateAlgo::Td3bc => format!("{}-for-{}", objective.name(), b.name()),
            _ => objective.name().to_string(),
        };
        let out = self.run.out.clone().unwrap_or_else(|| {
            crate::train::state::default_out(&self.data.dataset, &[&name], cfg.seed)
        });
        let s = crate::train::state::pretrain_state(
            &self.run.state_args(&self.data, out),
            objective,
            &cfg,
        )?;
        let fmt = |v: Option<f64>| v.map_or("-".to_string(), |v| format!("{v:.4}"));
        println!(
            "{} on state: {} updates on {} ({:.1} updates/s), loss {} -> {}",
            objective.name(),
            s.steps,
            s.device,
            s.updates_per_s,
            fmt(s.first_loss),
            fmt(s.final_loss)
        );
        println!("  encoder in {}", s.out_dir.display());
        Ok(())
    }

    pub fn run(&self) -> Result<()> {
        self.data.apply_memory_limit();
        if ObsKind::resolve(self.obs, &self.data.dataset)? == ObsKind::State {
            return self.run_state();
        }
        let summary = pretrain(PretrainArgs {
            dataset: self.data.dataset.clone(),
            data_dir: self.data.data_dir.clone(),
            config: self.config()?,
            device: self.run.device,
            out: self.run.out.clone(),
            resume: self.run.resume,
            force: self.run.force,
            quiet: self.run.quiet,
        })?;
        print_summary(&summary);
        Ok(())
    }

    /// The arguments after `vbpr` that parse back into this command (used by `vbpr sweep`).
    pub fn argv(&self) -> Vec<String> {
        let mut v = vec!["pretrain".to_string()];
        v.extend(self.data.argv());
        if let Some(obs) = self.obs {
            v.extend(["--obs".into(), obs.name().into()]);
        }
        v.extend(self.size.argv());
        for (flag, value) in [
            ("--lr", self.lr.map(|x| x.to_string())),
            ("--layout", self.layout.map(|l| l.name().to_string())),
            ("--objective", self.objective.map(|o| o.name().to_string())),
            ("--for", self.for_backbone.map(|b| b.name().to_string())),
        ] {
            if let Some(x) = value {
                v.extend([flag.to_string(), x]);
            }
        }
        v.extend(self.run.argv());
        v
    }
}

fn print_summary(s: &PretrainSummary) {
    let fmt = |v: Option<f64>| v.map_or("-".to_string(), |v| format!("{v:.4}"));
    println!(
        "pretraining ({}): {} updates on {} ({} layout)",
        s.objective.name(),
        s.steps,
        s.device,
        s.layout.name()
    );
    println!(
        "  loss {} -> {}   zeta {}   srank {}   {:.2} updates/s",
        fmt(s.first_loss),
        fmt(s.final_loss),
        s.final_zeta.map_or("-".into(), |z| z.to_string()),
        s.final_srank.map_or("-".into(), |z| z.to_string()),
        s.updates_per_s
    );
    println!("  results in {}", s.out_dir.display());
}
