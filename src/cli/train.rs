//! `vbpr train`.

use super::args::{set, DataArgs, EvalOpts, RunArgs, SizeArgs};
use super::data::ObsKind;
use crate::agent::{AgentConfig, Algo};
use crate::train::state::{StateAgentConfig, StateAlgo, StateEncoderChoice};
use crate::train::{train, EncoderChoice, TrainArgs, TrainSummary};
use anyhow::{bail, Context, Result};
use clap::Args;

/// The agent `vbpr train --algo` trains: the pixel agents, or on state (`--obs state`) the
/// BPR paper's D4RL backbones.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum TrainAlgo {
    Drqbc,
    Drqcql,
    Bc,
    /// TD3+BC on state (`--obs state`).
    Td3bc,
    /// CQL on state (`--obs state`; SAC-based, as the BPR authors' rlkit code).
    Cql,
    /// EDAC on state (`--obs state`; SAC with N critics and ensemble-gradient diversity, as
    /// the BPR authors' lifelong_rl code).
    Edac,
}

impl TrainAlgo {
    pub fn name(self) -> &'static str {
        match self {
            Self::Td3bc => "td3bc",
            Self::Cql => "cql",
            Self::Edac => "edac",
            other => other.pixel().expect("a pixel agent").name(),
        }
    }
    /// The pixel agent, or None for a state one.
    pub fn pixel(self) -> Option<Algo> {
        match self {
            Self::Drqbc => Some(Algo::Drqbc),
            Self::Drqcql => Some(Algo::Drqcql),
            Self::Bc => Some(Algo::Bc),
            Self::Td3bc | Self::Cql | Self::Edac => None,
        }
    }
    /// The state backbone, or None for a pixel agent.
    pub fn state(self) -> Option<StateAlgo> {
        match self {
            Self::Td3bc => Some(StateAlgo::Td3bc),
            Self::Cql => Some(StateAlgo::Cql),
            Self::Edac => Some(StateAlgo::Edac),
            _ => None,
        }
    }
}

impl From<Algo> for TrainAlgo {
    fn from(a: Algo) -> Self {
        match a {
            Algo::Drqbc => Self::Drqbc,
            Algo::Drqcql => Self::Drqcql,
            Algo::Bc => Self::Bc,
        }
    }
}

impl From<StateAlgo> for TrainAlgo {
    fn from(a: StateAlgo) -> Self {
        match a {
            StateAlgo::Td3bc => Self::Td3bc,
            StateAlgo::Cql => Self::Cql,
            StateAlgo::Edac => Self::Edac,
        }
    }
}

impl From<crate::sweep::Backbone> for TrainAlgo {
    fn from(b: crate::sweep::Backbone) -> Self {
        match b {
            crate::sweep::Backbone::Pixels(a) => a.into(),
            crate::sweep::Backbone::State(a) => a.into(),
        }
    }
}

/// How much of a pretrained encoder stays fixed.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum Freeze {
    /// The whole encoder: the heads sit on its 256-d features.
    All,
    /// Its convolutions: each head trains its own Linear-LayerNorm-tanh trunk.
    Conv,
}

/// Train an offline agent (DrQ+BC, DrQ+CQL, BC) on a frozen encoder or from scratch.
#[derive(Args, Clone, Debug, PartialEq)]
pub struct TrainCmd {
    #[arg(long, value_enum)]
    pub algo: TrainAlgo,
    #[command(flatten)]
    pub data: DataArgs,
    /// `state`: the BPR paper's D4RL half (a D4RL HDF5 file or a Minari dataset; `--algo td3bc|cql|edac`,
    /// `--encoder raw`, `random` or a `vbpr pretrain --obs state` run).
    /// Default: what the dataset's name says (a D4RL name or Minari id is state), else pixels.
    #[arg(long, value_enum)]
    pub obs: Option<ObsKind>,
    /// A `vbpr pretrain` run directory, `scratch` (on state: `raw`), or `random`: a fresh
    /// encoder, frozen untrained (on state: the one the backbone's authors pair with it).
    #[arg(long, default_value = "scratch")]
    pub encoder: EncoderChoice,
    /// With a pretrained encoder: how much of it to freeze (default: all for an encoder
    /// pretrained in the paper's layout, conv for the release layout).
    #[arg(long, value_enum)]
    pub freeze: Option<Freeze>,
    /// Co-train a fresh encoder with this objective in the same update as the agent (the BPR
    /// paper's co-training; with --encoder scratch).
    #[arg(long, value_enum)]
    pub cotrain: Option<Cotrain>,
    #[command(flatten)]
    pub size: SizeArgs,
    /// Turn augmentation off (a frozen encoder's features are then cached).
    #[arg(long)]
    pub no_augment: bool,
    /// dm_control task for evaluation, when the dataset name does not say it.
    #[arg(long)]
    pub task: Option<String>,
    #[command(flatten)]
    pub eval: EvalOpts,
    #[command(flatten)]
    pub run: RunArgs,
}

impl TrainCmd {
    /// The pixel agent, or a one-line error for a state one.
    fn pixel_algo(&self) -> Result<Algo> {
        self.algo.pixel().with_context(|| {
            format!(
                "--algo {} trains on state: add --obs state",
                self.algo.name()
            )
        })
    }

    pub fn config(&self) -> Result<AgentConfig> {
        let mut cfg = AgentConfig::load(self.pixel_algo()?, self.size.config.as_deref())?;
        if let Some(b) = self.size.budget {
            cfg.steps = b.budget().agent_steps;
        }
        set(&mut cfg.steps, self.size.steps);
        set(&mut cfg.batch_size, self.size.batch_size);
        set(&mut cfg.eval_every, self.eval.eval_every);
        set(&mut cfg.eval_episodes, self.eval.eval_episodes);
        if let Some(ds) = &self.eval.eval_distraction {
            cfg.eval_distractions = ds.clone();
        }
        set(&mut cfg.eval_max_steps, self.eval.eval_max_steps);
        set(&mut cfg.seed, self.run.seed);
        if self.no_augment {
            cfg.augment = false;
        }
        Ok(cfg)
    }

    pub fn args(&self) -> Result<TrainArgs> {
        Ok(TrainArgs {
            dataset: self.data.dataset.clone(),
            data_dir: self.data.data_dir.clone(),
            encoder: self.encoder.clone(),
            freeze_all: self.freeze.map(|f| f == Freeze::All),
            cotrain: self.cotrain.is_some(),
            config: self.config()?,
            device: self.run.device,
            out: self.run.out.clone(),
            resume: self.run.resume,
            force: self.run.force,
            quiet: self.run.quiet,
            task: self.task.clone(),
            backgrounds: crate::env::distraction::backgrounds_dir(self.eval.backgrounds.clone()),
            eval_workers: self.eval.eval_workers,
        })
    }

    pub fn run(&self) -> Result<()> {
        self.data.apply_memory_limit();
        if ObsKind::resolve(self.obs, &self.data.dataset)? == ObsKind::State {
            return self.run_state();
        }
        print_summary(&train(self.args()?)?);
        Ok(())
    }

    /// The resolved state-agent settings: shipped defaults, the config file, then the flags.
    pub fn state_config(&self) -> Result<StateAgentConfig> {
        if self.algo.state().is_none() {
            bail!(
                "--algo {} is a pixel agent; on state: td3bc, cql or edac",
                self.algo.name()
            );
        }
        if self.freeze.is_some() || self.no_augment || self.task.is_some() {
            bail!("--freeze, --no-augment and --task are for pixels");
        }
        let mut cfg = StateAgentConfig::load_for(&self.data.dataset, self.size.config.as_deref())?;
        if let Some(b) = self.size.budget {
            cfg.steps = b.budget().agent_steps;
        }
        set(&mut cfg.steps, self.size.steps);
        set(&mut cfg.batch_size, self.size.batch_size);
        set(&mut cfg.eval_every, self.eval.eval_every);
        set(&mut cfg.eval_episodes, self.eval.eval_episodes);
        set(&mut cfg.seed, self.run.seed);
        Ok(cfg)
    }

    fn run_state(&self) -> Result<()> {
        let cfg = self.state_config()?;
        let mut encoder = StateEncoderChoice::from_choice(&self.encoder)?;
        if self.cotrain.is_some() {
            if encoder != StateEncoderChoice::Raw {
                bail!("--cotrain bpr trains a fresh encoder: use it with --encoder raw");
            }
            encoder = StateEncoderChoice::Cotrain;
        }
        let kind = match &encoder {
            StateEncoderChoice::Raw => "raw".to_string(),
            StateEncoderChoice::Cotrain => "bpr-cotrain".to_string(),
            StateEncoderChoice::Random => "random".to_string(),
            StateEncoderChoice::Run(p) => {
                crate::model::state_encoder::load_state_encoder(p, &Default::default())?
                    .1
                    .objective
            }
        };
        let out = self.run.out.clone().unwrap_or_else(|| {
            crate::train::state::default_out(
                &self.data.dataset,
                &[self.algo.name(), &kind],
                cfg.seed,
            )
        });
        let mut args = self.run.state_args(&self.data, out);
        args.workers = self.eval.eval_workers;
        let algo = self.algo.state().expect("checked in state_config");
        let s = crate::train::state::train_state(&args, algo, &cfg, &encoder)?;
        println!(
            "{} on state: {} updates on {} ({:.1} updates/s)",
            algo.name(),
            s.updates,
            s.device,
            s.updates_per_s
        );
        if let Some(e) = &s.last_eval {
            println!(
                "  eval {} at update {}: return {:.1}, normalised score {:.1}",
                e.env, e.step, e.return_mean, e.normalized_score
            );
        }
        println!("  results in {}", s.out_dir.display());
        Ok(())
    }

    /// The arguments after `vbpr` that parse back into this command (used by `vbpr sweep`).
    pub fn argv(&self) -> Vec<String> {
        let mut v = vec![
            "train".to_string(),
            "--algo".into(),
            self.algo.name().into(),
        ];
        v.extend(self.data.argv());
        if let Some(obs) = self.obs {
            v.extend(["--obs".into(), obs.name().into()]);
        }
        v.extend(["--encoder".into(), self.encoder.to_string()]);
        if let Some(Cotrain::Bpr) = self.cotrain {
            v.extend(["--cotrain".into(), "bpr".into()]);
        }
        if let Some(f) = self.freeze {
            v.extend([
                "--freeze".into(),
                match f {
                    Freeze::All => "all",
                    Freeze::Conv => "conv",
                }
                .into(),
            ]);
        }
        v.extend(self.size.argv());
        for (flag, value) in [("--task", self.task.clone())] {
            if let Some(x) = value {
                v.extend([flag.to_string(), x]);
            }
        }
        if self.no_augment {
            v.push("--no-augment".into());
        }
        v.extend(self.eval.argv());
        v.extend(self.run.argv());
        v
    }
}

fn print_summary(s: &TrainSummary) {
    let fmt = |v: Option<f64>| v.map_or("-".to_string(), |v| format!("{v:.4}"));
    println!(
        "agent training: {} updates on {} ({:.2} updates/s)",
        s.updates, s.device, s.updates_per_s
    );
    println!(
        "  final actor loss {}   critic loss {}",
        fmt(s.final_actor_loss),
        fmt(s.final_critic_loss)
    );
    for e in &s.last_eval {
        println!(
            "  eval {:<24} return {:.1} ± {:.1}",
            e.distraction, e.mean, e.std
        );
    }
    println!("  results in {}", s.out_dir.display());
}

/// What `--cotrain` trains the encoder with.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum Cotrain {
    Bpr,
}
