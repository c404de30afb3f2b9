//! Flag groups several commands share, flattened into each with `#[command(flatten)]`.

use crate::device::DeviceChoice;
use crate::env::Distraction;
use clap::Args;
use std::path::PathBuf;

/// Which dataset.
#[derive(Args, Clone, Debug, PartialEq)]
pub struct DataArgs {
    /// Dataset name (e.g. cheetah_run_medium_expert; see datasets.md) or a shard directory.
    #[arg(long)]
    pub dataset: String,
    /// Root of the V-D4RL folders (default: $VBPR_DATA_DIR, else ./vd4rl_data).
    #[arg(long)]
    pub data_dir: Option<PathBuf>,
    /// Most memory the dataset may take once loaded (e.g. 8G, 512M; default: what the system
    /// has available, `MemAvailable`). A larger dataset stops before loading, with the size it
    /// needs. Same as $VBPR_MAX_MEMORY.
    #[arg(long, value_parser = crate::data::parse_bytes)]
    pub max_memory: Option<u64>,
}

impl DataArgs {
    pub fn argv(&self) -> Vec<String> {
        let mut v = vec!["--dataset".into(), self.dataset.clone()];
        if let Some(d) = &self.data_dir {
            v.extend(["--data-dir".into(), d.display().to_string()]);
        }
        if let Some(m) = self.max_memory {
            v.extend(["--max-memory".into(), m.to_string()]);
        }
        v
    }

    /// Make `--max-memory` the limit the loaders check (through `$VBPR_MAX_MEMORY`, which the
    /// processes a sweep starts inherit too).
    pub fn apply_memory_limit(&self) {
        if let Some(m) = self.max_memory {
            // Set at start-up, before any thread that reads the environment exists.
            std::env::set_var("VBPR_MAX_MEMORY", m.to_string());
        }
    }
}

/// Where and how a training run runs.
#[derive(Args, Clone, Debug, PartialEq)]
pub struct RunArgs {
    #[arg(long)]
    pub seed: Option<u64>,
    #[arg(long, value_enum, default_value_t = DeviceChoice::Auto)]
    pub device: DeviceChoice,
    /// Output directory (default under runs/).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Continue from the last checkpoint in --out.
    #[arg(long)]
    pub resume: bool,
    /// With --resume: continue even if the configuration differs from the checkpoint's (the
    /// differences are recorded in config.json).
    #[arg(long, requires = "resume")]
    pub force: bool,
    /// No progress bar.
    #[arg(long)]
    pub quiet: bool,
}

impl RunArgs {
    /// A state run's arguments (`--obs state`), writing to `out`.
    pub fn state_args(&self, data: &DataArgs, out: PathBuf) -> crate::train::state::StateRunArgs {
        crate::train::state::StateRunArgs {
            dataset: data.dataset.clone(),
            data_dir: data.data_dir.clone(),
            device: self.device,
            out,
            resume: self.resume,
            force: self.force,
            quiet: self.quiet,
            workers: 2,
        }
    }

    pub fn argv(&self) -> Vec<String> {
        let mut v = Vec::new();
        if let Some(s) = self.seed {
            v.extend(["--seed".into(), s.to_string()]);
        }
        v.extend(["--device".into(), device_name(self.device).into()]);
        if let Some(o) = &self.out {
            v.extend(["--out".into(), o.display().to_string()]);
        }
        if self.resume {
            v.push("--resume".into());
        }
        if self.force {
            v.push("--force".into());
        }
        if self.quiet {
            v.push("--quiet".into());
        }
        v
    }
}

pub fn device_name(d: DeviceChoice) -> &'static str {
    match d {
        DeviceChoice::Auto => "auto",
        DeviceChoice::Cpu => "cpu",
        DeviceChoice::Gpu => "gpu",
    }
}

/// Evaluation in dm_control while an agent trains.
#[derive(Args, Clone, Debug, PartialEq)]
pub struct EvalOpts {
    /// Evaluate every K updates (0 = never; also at update 0 and at the end).
    #[arg(long)]
    pub eval_every: Option<u64>,
    #[arg(long)]
    pub eval_episodes: Option<usize>,
    /// Comma-separated modes: none, train:<level>, test:<level>[:color+camera+background].
    #[arg(long, value_delimiter = ',')]
    pub eval_distraction: Option<Vec<Distraction>>,
    /// Agent steps per evaluation episode (500 = a full episode).
    #[arg(long)]
    pub eval_max_steps: Option<usize>,
    #[arg(long, default_value_t = 1)]
    pub eval_workers: usize,
    /// Folder of background images (DAVIS layout); else $VBPR_BACKGROUNDS.
    #[arg(long)]
    pub backgrounds: Option<PathBuf>,
}

impl EvalOpts {
    pub fn argv(&self) -> Vec<String> {
        let mut v = Vec::new();
        let mut opt = |flag: &str, value: Option<String>| {
            if let Some(x) = value {
                v.extend([flag.to_string(), x]);
            }
        };
        opt("--eval-every", self.eval_every.map(|x| x.to_string()));
        opt("--eval-episodes", self.eval_episodes.map(|x| x.to_string()));
        opt(
            "--eval-distraction",
            self.eval_distraction.as_ref().map(|ds| {
                ds.iter()
                    .map(Distraction::label)
                    .collect::<Vec<_>>()
                    .join(",")
            }),
        );
        opt(
            "--eval-max-steps",
            self.eval_max_steps.map(|x| x.to_string()),
        );
        opt("--eval-workers", Some(self.eval_workers.to_string()));
        opt(
            "--backgrounds",
            self.backgrounds.as_ref().map(|b| b.display().to_string()),
        );
        v
    }
}

/// A flag, when given, overrides the config's value.
pub fn set<T>(field: &mut T, flag: Option<T>) {
    if let Some(v) = flag {
        *field = v;
    }
}

/// How much a run trains and on what settings: the flags `vbpr pretrain` and `vbpr train` share.
#[derive(Args, Clone, Debug, Default, PartialEq)]
pub struct SizeArgs {
    /// JSON config overriding the shipped defaults' keys (configs/pretrain.json, configs/<algo>.json;
    /// on state configs/pretrain-state.json, configs/agent-state.json).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// A budget preset from configs/budgets.json: sets --steps.
    #[arg(long, value_enum)]
    pub budget: Option<crate::config::BudgetName>,
    #[arg(long)]
    pub steps: Option<u64>,
    #[arg(long)]
    pub batch_size: Option<usize>,
}

impl SizeArgs {
    pub fn argv(&self) -> Vec<String> {
        let mut v = Vec::new();
        if let Some(c) = &self.config {
            v.extend(["--config".into(), c.display().to_string()]);
        }
        if let Some(b) = self.budget {
            v.extend(["--budget".into(), b.key().into()]);
        }
        if let Some(x) = self.steps {
            v.extend(["--steps".into(), x.to_string()]);
        }
        if let Some(x) = self.batch_size {
            v.extend(["--batch-size".into(), x.to_string()]);
        }
        v
    }
}
