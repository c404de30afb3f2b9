//! `vbpr collect`: roll out a behaviour policy in dm_control and write V-D4RL 84px HDF5
//! shards (501 rows per full episode, reset row first) that `vbpr pretrain` reads, plus a
//! dataset card. Shards are written as soon as their episodes are done.

use super::policy_spec::PolicySpec;
use super::pool::{run_pool, Play};
use crate::data::names::Level;
use crate::data::writer::{write_hdf5_shard, EpisodeRows};
use crate::env::distraction::{Distraction, DistractionMode};
use crate::env::rollout::FULL_EPISODE_STEPS;
use crate::env::server::EnvSpec;
use crate::rng::{check_episodes, episode_seed};
use crate::stats::mean_std;
use anyhow::{bail, Result};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

#[derive(Clone, Debug)]
pub struct CollectArgs {
    pub task: String,
    pub policy: PolicySpec,
    pub episodes: usize,
    pub distraction: Distraction,
    pub seed: u64,
    pub out: PathBuf,
    /// With a level, shards go to V-D4RL's layout under `out` (see `dataset_dir`).
    pub level: Option<Level>,
    pub shard_episodes: usize,
    pub workers: usize,
    pub max_steps: usize,
    pub backgrounds: Option<PathBuf>,
    pub quiet: bool,
}

impl CollectArgs {
    pub fn new(task: &str, policy: PolicySpec, episodes: usize, out: PathBuf) -> Self {
        CollectArgs {
            task: task.to_string(),
            policy,
            episodes,
            distraction: Distraction::none(),
            seed: 0,
            out,
            level: None,
            shard_episodes: 250,
            workers: 1,
            max_steps: FULL_EPISODE_STEPS,
            backgrounds: None,
            quiet: false,
        }
    }
}

/// Where shards go: `out` itself, or with a level `out/main/<task>/<level>/84px`, or for a
/// `train:<d>` distraction `out/distracting/<domain>_<level>/84px/<d>` (V-D4RL's layout).
pub fn dataset_dir(
    out: &Path,
    task: &str,
    level: Option<Level>,
    distraction: &Distraction,
) -> Result<PathBuf> {
    let Some(level) = level.map(Level::name) else {
        return Ok(out.to_path_buf());
    };
    Ok(match distraction.mode {
        DistractionMode::None => out.join("main").join(task).join(level).join("84px"),
        DistractionMode::Train(d) => {
            let (domain, _) = crate::env::split_task(task)?;
            out.join("distracting")
                .join(format!("{domain}_{level}"))
                .join("84px")
                .join(d.name())
        }
        DistractionMode::Test(_) => bail!(
            "datasets are recorded with a fixed distraction: use train:<level>, not test:<level>"
        ),
    })
}

#[derive(Debug, serde::Serialize)]
pub struct DatasetCard {
    pub task: String,
    pub level: Option<Level>,
    pub policy: String,
    pub noise: Option<f64>,
    pub distraction: String,
    pub episodes: usize,
    pub transitions: usize,
    pub return_mean: f64,
    pub return_std: f64,
    pub seed: u64,
    pub max_steps: usize,
    pub shards: Vec<String>,
    pub vbpr_version: String,
}

pub fn run_collect(args: &CollectArgs) -> Result<DatasetCard> {
    if args.episodes == 0 || args.shard_episodes == 0 {
        bail!("--episodes and --shard-episodes must be at least 1");
    }
    check_episodes(args.seed, args.episodes)?;
    args.distraction.server_json(args.backgrounds.as_ref())?;
    let dir = dataset_dir(&args.out, &args.task, args.level, &args.distraction)?;
    std::fs::create_dir_all(&dir)?;
    let jobs: Vec<u64> = (0..args.episodes as u64).collect();
    let bar = (!args.quiet).then(|| crate::progress::bar(jobs.len() as u64, "episodes"));
    let mut pending: BTreeMap<usize, EpisodeRows> = BTreeMap::new();
    let mut returns = vec![f64::NAN; args.episodes];
    let mut shards = Vec::new();
    let (mut transitions, mut next_shard) = (0usize, 0usize);
    let n_shards = args.episodes.div_ceil(args.shard_episodes);
    let play = Play {
        workers: args.workers,
        policy: &args.policy,
        policy_seed: args.seed,
        max_steps: args.max_steps,
        record: true,
    };
    let outcome = run_pool(
        &jobs,
        &play,
        |&e| {
            EnvSpec::vd4rl(
                &args.task,
                episode_seed(args.seed, e),
                args.distraction.clone(),
                args.backgrounds.clone(),
            )
        },
        |&e| e,
        |i, rollout| {
            returns[i] = rollout.episode_return;
            transitions += rollout.length;
            pending.insert(i, rollout.rows.expect("recorded"));
            // Write every shard whose episodes are all in.
            while next_shard < n_shards {
                let lo = next_shard * args.shard_episodes;
                let hi = (lo + args.shard_episodes).min(args.episodes);
                if !(lo..hi).all(|e| pending.contains_key(&e)) {
                    break;
                }
                let eps: Vec<EpisodeRows> = (lo..hi).map(|e| pending.remove(&e).unwrap()).collect();
                let name = format!("{next_shard:03}_{}_{}.hdf5", args.task, args.policy.slug());
                write_hdf5_shard(
                    &dir.join(&name),
                    [3, 84, 84],
                    eps[0].actions.len() / eps[0].rows(),
                    &eps,
                )?;
                shards.push(name);
                next_shard += 1;
            }
            if let Some(b) = &bar {
                b.inc(1);
                b.set_message(format!("return {:.1}", rollout.episode_return));
            }
            Ok(())
        },
    );
    if let Some(b) = &bar {
        b.finish_and_clear();
    }
    outcome?;
    let (return_mean, return_std) = mean_std(&returns);
    let card = DatasetCard {
        task: args.task.clone(),
        level: args.level,
        policy: args.policy.name(),
        noise: args.policy.noise(),
        distraction: args.distraction.label(),
        episodes: args.episodes,
        transitions,
        return_mean,
        return_std,
        seed: args.seed,
        max_steps: args.max_steps,
        shards,
        vbpr_version: crate::version().to_string(),
    };
    crate::config::write_json(&dir.join("dataset_card.json"), &card)?;
    Ok(card)
}

/// Collect a V-D4RL level from a behaviour run (`vbpr behaviour train`): `expert` = its final
/// policy, `medium` = the checkpoint whose return is closest to half of expert's,
/// `medium_expert` = half the episodes from each (shards of both in one directory, as V-D4RL),
/// `medium_replay` = the policies the training passed through on its way to `medium`, episodes
/// spread evenly over those checkpoints (V-D4RL's is the SAC replay buffer up to medium return;
/// ARS has no pixel replay buffer, so its visited policies are re-rendered instead).
pub fn run_collect_from_behaviour(
    args: &CollectArgs,
    run: &Path,
    noise: f64,
) -> Result<DatasetCard> {
    use crate::behaviour::levels::{level_checkpoint, replay_checkpoints};
    let Some(level) = args.level else {
        bail!(
            "{}: collecting from a behaviour run needs --level (medium, expert, medium_expert or medium_replay)",
            run.display()
        );
    };
    let parts: Vec<(PathBuf, usize)> = match level {
        Level::Medium | Level::Expert => vec![(level_checkpoint(run, level)?, args.episodes)],
        Level::MediumExpert => vec![
            (level_checkpoint(run, Level::Medium)?, args.episodes / 2),
            (
                level_checkpoint(run, Level::Expert)?,
                args.episodes - args.episodes / 2,
            ),
        ],
        Level::MediumReplay => spread_episodes(replay_checkpoints(run)?, args.episodes),
        Level::Random => bail!(
            "{}: level random is collected with --policy random, not from a behaviour run",
            run.display()
        ),
    };
    let mut cards = Vec::new();
    for (k, (path, episodes)) in parts.into_iter().enumerate().filter(|p| p.1 .1 > 0) {
        let part_args = CollectArgs {
            policy: PolicySpec::StateFile { path, noise },
            episodes,
            // Distinct environment seeds for each part.
            seed: args.seed + k as u64,
            ..args.clone()
        };
        cards.push(run_collect(&part_args)?);
    }
    let n: usize = cards.iter().map(|c| c.episodes).sum();
    let mean = cards
        .iter()
        .map(|c| c.episodes as f64 * c.return_mean)
        .sum::<f64>()
        / n as f64;
    let second = cards
        .iter()
        .map(|c| c.episodes as f64 * (c.return_std.powi(2) + c.return_mean.powi(2)))
        .sum::<f64>()
        / n as f64;
    let card = DatasetCard {
        task: args.task.clone(),
        level: args.level,
        policy: cards
            .iter()
            .map(|c| c.policy.clone())
            .collect::<Vec<_>>()
            .join(" + "),
        noise: Some(noise),
        distraction: args.distraction.label(),
        episodes: n,
        transitions: cards.iter().map(|c| c.transitions).sum(),
        return_mean: mean,
        return_std: (second - mean * mean).max(0.0).sqrt(),
        seed: args.seed,
        max_steps: args.max_steps,
        shards: cards.iter().flat_map(|c| c.shards.clone()).collect(),
        vbpr_version: crate::version().to_string(),
    };
    let dir = dataset_dir(&args.out, &args.task, args.level, &args.distraction)?;
    crate::config::write_json(&dir.join("dataset_card.json"), &card)?;
    Ok(card)
}

/// `episodes` spread as evenly as possible over `items`, in order (with fewer episodes than
/// items, evenly spaced items get one each).
pub fn spread_episodes<T: Clone>(items: Vec<T>, episodes: usize) -> Vec<(T, usize)> {
    let n = items.len();
    let mut counts = vec![0usize; n];
    for e in 0..episodes {
        counts[e * n / episodes] += 1;
    }
    items
        .into_iter()
        .zip(counts)
        .filter(|(_, c)| *c > 0)
        .collect()
}

#[cfg(test)]
mod tests {
    use super::spread_episodes;

    #[test]
    fn spread_covers_every_episode_evenly() {
        let s = spread_episodes(vec!['a', 'b', 'c', 'd'], 10);
        assert_eq!(s, vec![('a', 3), ('b', 2), ('c', 3), ('d', 2)]);
        let few = spread_episodes(vec![1, 2, 3, 4, 5, 6], 3);
        assert_eq!(few, vec![(1, 1), (3, 1), (5, 1)]);
        assert_eq!(spread_episodes(vec![7], 4), vec![(7, 4)]);
    }
}
