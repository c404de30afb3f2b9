//! Data commands: `vbpr inspect`, `vbpr synth`, `vbpr collect`.

use super::args::DataArgs;
use crate::data::names::Level;
use crate::env::distraction::backgrounds_dir;
use crate::env::Distraction;
use crate::eval::collect::{self, CollectArgs};
use crate::eval::PolicySpec;
use anyhow::{Context, Result};
use clap::Args;
use std::path::PathBuf;

pub use crate::data::ObsKind;

/// Load a dataset and print what it holds.
#[derive(Args, Clone, Debug, PartialEq)]
pub struct InspectCmd {
    #[command(flatten)]
    pub data: DataArgs,
    /// `state`: a D4RL name (`halfcheetah-medium-expert-v2`), a Minari id
    /// (`mujoco/halfcheetah/expert-v0`) or a path to either (see datasets.md).
    /// Default: what the dataset's name says (a D4RL name or Minari id is state), else pixels.
    #[arg(long, value_enum)]
    pub obs: Option<ObsKind>,
}

impl InspectCmd {
    pub fn run(&self) -> Result<()> {
        self.data.apply_memory_limit();
        if ObsKind::resolve(self.obs, &self.data.dataset)? == ObsKind::State {
            return inspect_state(&self.data);
        }
        let spec = crate::data::resolve_dataset(&self.data.dataset, self.data.data_dir.as_deref())?;
        let (store, report) =
            crate::data::FrameStore::load(&spec.files, spec.format, Default::default())?;
        println!(
            "{}: {} shard(s), format {:?}, task {}",
            spec.dir.display(),
            spec.files.len(),
            spec.format,
            spec.task.as_deref().unwrap_or("?")
        );
        println!("{report}");
        println!(
            "frame {:?}, action dim {}",
            store.frame_shape(),
            store.action_dim()
        );
        Ok(())
    }
}

/// `vbpr inspect --obs state`: transitions, episodes, returns and their normalised scores.
fn inspect_state(data: &DataArgs) -> Result<()> {
    use crate::data::state::{load_state_dataset, normalized_score};
    let ds = load_state_dataset(&data.dataset, data.data_dir.as_deref())?;
    println!(
        "{}: {:?}, env {}, {} transitions ({} terminal), {} episodes, state dim {}, action dim {}",
        ds.path.display(),
        ds.format,
        if ds.env.is_empty() { "?" } else { &ds.env },
        ds.len(),
        ds.dones.iter().filter(|&&d| d > 0.0).count(),
        ds.episode_returns.len(),
        ds.obs_dim,
        ds.action_dim
    );
    let (mean, std) = crate::stats::mean_std(&ds.episode_returns);
    match ds.reference {
        Some(r) => println!(
            "episode return {mean:.1} ± {std:.1} (normalised score {:.1} ± {:.1}; reference random {:.1}, expert {:.1})",
            normalized_score(mean, r),
            100.0 * std / (r.1 - r.0),
            r.0,
            r.1
        ),
        None => println!("episode return {mean:.1} ± {std:.1} (no reference scores for this env)"),
    }
    Ok(())
}

/// Write the built-in synthetic dataset (V-D4RL 84px layout) to a directory.
#[derive(Args, Clone, Debug, PartialEq)]
pub struct SynthCmd {
    #[arg(long)]
    pub out: PathBuf,
    #[arg(long, default_value_t = 2)]
    pub shards: usize,
    #[arg(long, default_value_t = 4)]
    pub episodes_per_shard: usize,
    #[arg(long, default_value_t = 101)]
    pub rows_per_episode: usize,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
}

impl SynthCmd {
    pub fn run(&self) -> Result<()> {
        let spec = crate::synthetic::SyntheticSpec {
            shards: self.shards,
            episodes_per_shard: self.episodes_per_shard,
            rows_per_episode: self.rows_per_episode,
            seed: self.seed,
            ..Default::default()
        };
        let files = crate::synthetic::write_synthetic_dataset(&self.out, &spec)?;
        println!("wrote {} shard(s) to {}", files.len(), self.out.display());
        Ok(())
    }
}

/// Roll out a policy in dm_control and write V-D4RL 84px HDF5 shards plus a dataset card.
#[derive(Args, Clone, Debug, PartialEq)]
pub struct CollectCmd {
    /// dm_control task, e.g. cheetah_run.
    #[arg(long)]
    pub task: String,
    /// random, zero, a `vbpr train` run directory, or a behaviour run DIR[:checkpoint].
    #[arg(long)]
    pub policy: String,
    #[arg(long)]
    pub episodes: usize,
    /// none, or train:<level>[:kinds] (kinds joined by +: color+camera+background).
    #[arg(long, default_value = "none")]
    pub distraction: Distraction,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    #[arg(long)]
    pub out: PathBuf,
    /// Write into V-D4RL's layout under --out (main/<task>/<level>/84px); from a behaviour run,
    /// also picks its checkpoints (expert = final, medium = closest to half of expert, …).
    #[arg(long, value_enum)]
    pub level: Option<Level>,
    #[arg(long, default_value_t = 250)]
    pub shard_episodes: usize,
    #[arg(long, default_value_t = 1)]
    pub workers: usize,
    /// Agent steps per episode (a full DMC episode is 500).
    #[arg(long, default_value_t = 500)]
    pub max_steps: usize,
    /// Folder of background images (DAVIS layout); else $VBPR_BACKGROUNDS.
    #[arg(long)]
    pub backgrounds: Option<PathBuf>,
    /// Gaussian action noise for a behaviour policy.
    #[arg(long, default_value_t = 0.0)]
    pub noise: f64,
    #[arg(long)]
    pub quiet: bool,
}

impl CollectCmd {
    pub fn run(&self) -> Result<()> {
        let policy = PolicySpec::parse_with_noise(&self.policy, self.noise);
        let args = CollectArgs {
            distraction: self.distraction.clone(),
            seed: self.seed,
            level: self.level,
            shard_episodes: self.shard_episodes,
            workers: self.workers,
            max_steps: self.max_steps,
            backgrounds: backgrounds_dir(self.backgrounds.clone()),
            quiet: self.quiet,
            ..CollectArgs::new(&self.task, policy, self.episodes, self.out.clone())
        };
        let run = PathBuf::from(&self.policy);
        let behaviour_run = crate::behaviour::final_policy_file(&run).is_some();
        // A behaviour run with a level picks its checkpoints (see run_collect_from_behaviour).
        let by_level = behaviour_run
            && matches!(
                self.level,
                Some(Level::Medium | Level::Expert | Level::MediumExpert | Level::MediumReplay)
            );
        let card = if by_level {
            collect::run_collect_from_behaviour(&args, &run, self.noise)?
        } else {
            collect::run_collect(&args)?
        };
        println!(
            "collected {} episodes ({} transitions) of {} with {}: return {:.1} ± {:.1}",
            card.episodes,
            card.transitions,
            card.task,
            card.policy,
            card.return_mean,
            card.return_std
        );
        let dir = collect::dataset_dir(&args.out, &self.task, args.level, &args.distraction)?;
        println!("shards in {}", dir.display());
        Ok(())
    }
}

/// What `vbpr convert` writes.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
pub enum ConvertTo {
    /// The Minari 0.5 layout (`minari.load_dataset` reads it).
    Minari,
}

/// Convert a D4RL HDF5 file (D4RL's own or one `vbpr behaviour d4rl` wrote) to a Minari dataset.
#[derive(Args, Clone, Debug, PartialEq)]
pub struct ConvertCmd {
    #[arg(long, value_enum)]
    pub to: ConvertTo,
    /// The D4RL HDF5 file.
    pub file: PathBuf,
    /// The Minari dataset id (default: vbpr/<env>/<level>-v<k> from the file's name, e.g.
    /// halfcheetah_medium_expert-v5.hdf5 → vbpr/halfcheetah/medium-expert-v5).
    #[arg(long)]
    pub id: Option<String>,
    /// The Minari root (default $MINARI_DATASETS_PATH, else ~/.minari/datasets).
    #[arg(long)]
    pub out: Option<PathBuf>,
}

/// `vbpr/<env>/<level>-v<k>` of a D4RL file name (`hopper_medium_replay-v2.hdf5`).
pub fn minari_id_of(file: &std::path::Path) -> Option<String> {
    let stem = file.file_stem()?.to_str()?;
    let (name, version) = stem.rsplit_once("-v")?;
    let (env, level) = name.split_once('_')?;
    Some(format!("vbpr/{env}/{}-v{version}", level.replace('_', "-")))
}

impl ConvertCmd {
    pub fn run(&self) -> Result<()> {
        let ConvertTo::Minari = self.to;
        let id = match &self.id {
            Some(id) => id.clone(),
            None => minari_id_of(&self.file).with_context(|| {
                format!(
                    "{}: cannot tell a Minari id from the file's name; pass --id namespace/env/name-vN",
                    self.file.display()
                )
            })?,
        };
        let rows = crate::data::state::read_d4rl_rows(&self.file)?;
        let env = crate::env::gymnasium_env_for(&self.file.to_string_lossy());
        let root = self
            .out
            .clone()
            .unwrap_or_else(crate::data::catalogue::minari_root);
        let dir = crate::data::minari_writer::write_minari(
            &root,
            &rows,
            &crate::data::minari_writer::MinariInfo {
                dataset_id: &id,
                env,
                reference: env.and_then(crate::data::state::d4rl_reference),
                description: format!(
                    "{} converted by vbpr {} (env_spec: the Gymnasium env vbpr evaluates it in)",
                    self.file.display(),
                    crate::version()
                ),
            },
        )?;
        println!(
            "{}: {} transitions as Minari dataset {id} in {} (minari.load_dataset(\"{id}\") with MINARI_DATASETS_PATH={})",
            self.file.display(),
            rows.len(),
            dir.display(),
            root.display()
        );
        Ok(())
    }
}
