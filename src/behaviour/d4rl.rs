//! D4RL's recipe for state datasets, on a vbpr SAC run in a Gymnasium MuJoCo environment
//! (`vbpr behaviour d4rl`; no D4RL download is possible here and its v2 envs need mujoco-py).
//!
//! D4RL (Fu et al. 2020, §5 and its `scripts/generation`): SAC trained online; **expert** = the
//! final policy's rollouts; **medium** = the rollouts of a policy stopped early at about one third
//! of expert's return; **medium-expert** = medium then expert, concatenated; **medium-replay** =
//! the replay buffer up to the medium policy. Here: expert = the run's final policy (or, with
//! [`ExpertPolicy::Best`], its best evaluated checkpoint: a SAC run whose last evaluation fell
//! into one of SAC's dips on Hopper would otherwise give an "expert" below its medium), medium =
//! the evaluated checkpoint before the expert's step whose return is nearest D4RL's own medium
//! level for the environment ([`MediumLevel`]: or a third of the expert's, or a score; ties: the
//! earlier), medium-replay = the first `step(medium)` transitions of the run's replay buffer (which holds
//! every transition in order). Expert and medium hold D4RL's 1M transitions each by default
//! ([`DatasetBudget::Samples`]: episodes until that many, the last one cut), medium-expert 2M. Rollouts act with the policy's mean action plus Gaussian noise
//! (`noise`, clipped to [−1, 1]) — D4RL sampled from SAC's own Gaussian; a policy file keeps only
//! the mean. Each dataset is a D4RL HDF5 file named as D4RL names them, with `-v5` for the
//! Gymnasium env it came from (`halfcheetah_medium_expert-v5.hdf5`), and a card beside it.

use super::mlp::MlpPolicyFile;
use super::{checkpoint_file, state_only, ReturnsLine};
use crate::data::state_writer::{write_d4rl_hdf5, D4rlRows};
use crate::env::rollout::run_jobs;
use crate::rng::{env_seed, rng_for, stream, EnvPurpose};
use anyhow::{bail, Context, Result};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// The datasets of the recipe, in the order they are written.
pub const LEVELS: [&str; 4] = ["expert", "medium", "medium-expert", "medium-replay"];

/// Which policy of the SAC run is the expert.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, clap::ValueEnum)]
pub enum ExpertPolicy {
    /// The final policy (D4RL's: a policy trained to completion).
    #[default]
    Final,
    /// The evaluated checkpoint with the highest evaluation return (ties: the earlier).
    Best,
}

/// Which checkpoint of the SAC run the medium level rolls out: the evaluated one before the
/// expert's whose (noise-free) evaluation return is nearest a target.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum MediumLevel {
    /// D4RL's own medium data's level for the environment ([`D4RL_MEDIUM_SCORES`]): the
    /// default, so a medium-expert mixture is as far apart as D4RL's.
    D4rl,
    /// A third of the expert's evaluation return (D4RL's paper's wording; the rule of every card
    /// vbpr wrote before 2026-12-25, whose medium sets score ≈ 28 normalised).
    ThirdOfExpert,
    /// This D4RL normalised score.
    Score(f64),
}

/// D4RL's own medium files' normalised scores, roughly (halfcheetah 40–43, hopper 44–58,
/// walker2d 62–80 across its versions): the level `MediumLevel::D4rl` aims the checkpoint at.
pub const D4RL_MEDIUM_SCORES: [(&str, f64); 3] =
    [("halfcheetah", 40.0), ("hopper", 45.0), ("walker2d", 60.0)];

impl std::str::FromStr for MediumLevel {
    type Err = String;
    fn from_str(s: &str) -> std::result::Result<Self, String> {
        match s {
            "d4rl" => Ok(Self::D4rl),
            "third" => Ok(Self::ThirdOfExpert),
            _ => match s.parse::<f64>() {
                Ok(x) if x.is_finite() => Ok(Self::Score(x)),
                _ => Err(format!(
                    "'{s}': expected d4rl, third or a D4RL normalised score (e.g. 40)"
                )),
            },
        }
    }
}

impl MediumLevel {
    /// The evaluation return the medium checkpoint is picked nearest to, and the rule in words
    /// for the card.
    pub fn target(self, task: &str, expert_return: f64) -> Result<(f64, String)> {
        let reference = crate::data::state::d4rl_reference(task);
        let return_of = |score: f64| -> Result<f64> {
            let (lo, hi) = reference
                .with_context(|| format!("{task}: no D4RL reference returns for a score"))?;
            Ok(lo + score / 100.0 * (hi - lo))
        };
        match self {
            Self::ThirdOfExpert => Ok((
                expert_return / 3.0,
                "nearest a third of its return".to_string(),
            )),
            Self::Score(x) => Ok((return_of(x)?, format!("nearest a normalised score of {x}"))),
            Self::D4rl => {
                let env = crate::env::d4rl_env_name(task);
                let (_, x) = D4RL_MEDIUM_SCORES
                    .iter()
                    .find(|(name, _)| *name == env)
                    .with_context(|| {
                        format!(
                            "{task}: no D4RL medium level known; pass --medium third or a score"
                        )
                    })?;
                Ok((
                    return_of(*x)?,
                    format!("nearest D4RL's medium level ({x} normalised)"),
                ))
            }
        }
    }
}

/// How much each of expert and medium holds (medium-expert: both; medium-replay: the replay
/// buffer up to medium).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum DatasetBudget {
    /// D4RL's: episodes until this many transitions, the last episode cut there (early
    /// terminations count as they come: a policy that falls plays more episodes).
    Samples(usize),
    /// Whole episodes.
    Episodes(usize),
}

/// D4RL's size for expert and medium (its `generation` scripts' `num_samples`).
pub const D4RL_SAMPLES: usize = 1_000_000;

/// The files a dataset is written as.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, clap::ValueEnum)]
pub enum DatasetFormat {
    /// D4RL's HDF5 file (`halfcheetah_medium_expert-v5.hdf5`) with a card beside it.
    #[default]
    D4rl,
    /// A Minari 0.5 dataset `vbpr/<env>/<level>-v5` under the output folder (a Minari root),
    /// its card in the dataset's folder.
    Minari,
}

#[derive(Clone, Debug)]
pub struct D4rlArgs {
    /// A finished `vbpr behaviour train --algo sac` run in a Gymnasium environment.
    pub run: PathBuf,
    /// The folder the D4RL files go in, or with [`DatasetFormat::Minari`] the Minari root.
    pub out: PathBuf,
    pub format: DatasetFormat,
    pub budget: DatasetBudget,
    pub noise: f64,
    pub expert: ExpertPolicy,
    pub medium: MediumLevel,
    pub seed: u64,
    pub workers: usize,
    pub quiet: bool,
}

/// `<file>.card.json`: how a dataset was made.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct StateDatasetCard {
    pub name: String,
    pub file: String,
    pub env: String,
    pub level: String,
    pub generator_run: String,
    /// The policies whose rollouts it holds (agent step and evaluation return at that step).
    pub policies: Vec<PolicyUsed>,
    pub transitions: usize,
    pub episodes: usize,
    pub return_mean: f64,
    pub return_min: f64,
    pub return_max: f64,
    pub normalized_score_mean: Option<f64>,
    pub action_noise: f64,
    /// What expert and medium were rolled out to (cards written before it: 100 episodes).
    #[serde(default)]
    pub budget: Option<DatasetBudget>,
    pub seed: u64,
    pub recipe: String,
    pub vbpr_version: String,
}

#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct PolicyUsed {
    pub step: u64,
    pub eval_return: f64,
}

/// The dataset name (`halfcheetah-medium-expert-v5`) of a level.
pub fn dataset_name(gym_id: &str, level: &str) -> String {
    format!("{}-{level}-v5", crate::env::d4rl_env_name(gym_id))
}

/// The evaluated lines with a checkpoint and a finite return.
fn evaluated(lines: &[ReturnsLine]) -> impl Iterator<Item = &ReturnsLine> {
    lines
        .iter()
        .filter(|l| l.checkpoint.is_some() && l.eval_return.is_some_and(f64::is_finite))
}

/// The medium checkpoint: the evaluated line before step `before` (the expert's) whose return
/// is nearest `target` (ties: the earlier).
pub fn pick_medium(lines: &[ReturnsLine], target: f64, before: u64) -> Option<&ReturnsLine> {
    evaluated(lines)
        .filter(|l| l.iteration < before)
        .min_by(|a, b| {
            let d = |l: &ReturnsLine| (l.eval_return.unwrap() - target).abs();
            d(a).total_cmp(&d(b)).then(a.iteration.cmp(&b.iteration))
        })
}

/// The best checkpoint: the evaluated line with the highest return (ties: the earlier).
pub fn pick_best(lines: &[ReturnsLine]) -> Option<&ReturnsLine> {
    evaluated(lines).min_by(|a, b| {
        let r = |l: &ReturnsLine| l.eval_return.unwrap();
        r(b).total_cmp(&r(a)).then(a.iteration.cmp(&b.iteration))
    })
}

/// Episode `e`'s environment seed for policy `level` (1 expert, 2 medium). The seed's episode
/// field holds 4096 episodes; later ones go in blocks of their own (`level + 4·block`), so the
/// first 4096 keep the seeds every earlier dataset was rolled out with.
fn episode_env_seed(seed: u64, level: u64, e: u64) -> Result<u64> {
    env_seed(
        EnvPurpose::StateDataset,
        seed,
        level + 4 * (e >> 12),
        e & 0xfff,
    )
}

/// Roll `policy` out to the budget: episodes `0, 1, 2, …` in order (each from its own
/// environment seed and noise generator, so the result does not depend on how many run at
/// once), until the episodes or the samples are reached; samples cut the last episode.
fn rollouts(task: &str, policy: &MlpPolicyFile, args: &D4rlArgs, level: u64) -> Result<D4rlRows> {
    let (total, unit) = match args.budget {
        DatasetBudget::Samples(n) => (n, "transitions"),
        DatasetBudget::Episodes(n) => (n, "episodes"),
    };
    let bar = (!args.quiet).then(|| crate::progress::bar(total as u64, unit));
    let mut all = D4rlRows::new(policy.state_dim, policy.action_dim);
    let mut played = 0u64;
    let done = |all: &D4rlRows, played: u64| match args.budget {
        DatasetBudget::Samples(n) => all.len() >= n,
        DatasetBudget::Episodes(n) => played >= n as u64,
    };
    while !done(&all, played) {
        // Enough episodes for what is left at the mean length so far (a few per worker to
        // start), then the rest in order; episodes past the budget are dropped.
        let count = match args.budget {
            DatasetBudget::Episodes(n) => n as u64 - played,
            DatasetBudget::Samples(_) if played == 0 => (4 * args.workers.max(1)) as u64,
            DatasetBudget::Samples(n) => {
                let mean = all.len() as f64 / played as f64;
                (((n - all.len()) as f64 / mean.max(1.0)).ceil() as u64).max(args.workers as u64)
            }
        };
        let jobs: Vec<u64> = (played..played + count).collect();
        for &e in &jobs {
            episode_env_seed(args.seed, level, e)?;
        }
        let mut episodes: Vec<Option<D4rlRows>> = vec![None; jobs.len()];
        run_jobs(
            &jobs,
            args.workers,
            |&e| {
                state_only(
                    task,
                    episode_env_seed(args.seed, level, e).expect("checked"),
                )
            },
            |&e| format!("{task} dataset episode {e}"),
            || (),
            |_, server, &e| {
                let mut rng = rng_for(args.seed, stream::POLICY, (level << 32) | e);
                let mut rows = D4rlRows::new(policy.state_dim, policy.action_dim);
                let mut obs = server.reset()?;
                // Gymnasium's time limit ends every episode (1000 steps); this bounds a broken one.
                for _ in 0..100_000 {
                    let mut a = policy.act(&obs.state);
                    super::add_action_noise(&mut a, args.noise, &mut rng);
                    let step = server.step(&a)?;
                    let terminal = step.discount == 0.0;
                    rows.push(
                        &obs.state,
                        &a,
                        step.reward,
                        &step.obs.state,
                        terminal,
                        step.last,
                    );
                    obs = step.obs;
                    if step.last {
                        return Ok(rows);
                    }
                }
                bail!("{task}: episode {e} did not end in 100,000 steps")
            },
            |i, rows| {
                episodes[i] = Some(rows);
                Ok(())
            },
        )?;
        for rows in episodes.into_iter().flatten() {
            if done(&all, played) {
                break;
            }
            all.extend(&rows);
            played += 1;
        }
        if let Some(b) = &bar {
            b.set_position(match args.budget {
                DatasetBudget::Samples(_) => all.len() as u64,
                DatasetBudget::Episodes(_) => played,
            });
        }
    }
    if let Some(b) = &bar {
        b.finish_and_clear();
    }
    if let DatasetBudget::Samples(n) = args.budget {
        all.truncate(n);
    }
    Ok(all)
}

/// The replay buffer's first `steps` transitions as D4RL rows: an episode ends where the next
/// row does not start from this row's next state (or at a terminal).
fn replay_rows(replay: &super::sac::StateReplay, steps: usize) -> D4rlRows {
    let (s, a) = (replay.state_dim, replay.action_dim);
    let n = steps.min(replay.reward.len());
    let mut rows = D4rlRows::new(s, a);
    for i in 0..n {
        let next = &replay.next_state[i * s..][..s];
        let terminal = replay.discount[i] == 0.0;
        let cut = i + 1 == n || replay.state[(i + 1) * s..][..s] != *next;
        rows.push(
            &replay.state[i * s..][..s],
            &replay.action[i * a..][..a],
            replay.reward[i] as f64,
            next,
            terminal,
            cut,
        );
    }
    rows
}

/// Write the four datasets of the recipe from a SAC run; returns their cards.
pub fn generate(args: &D4rlArgs) -> Result<Vec<StateDatasetCard>> {
    let run = &args.run;
    let config: serde_json::Value =
        crate::config::load_json(&run.join(crate::checkpoint::CONFIG_FILE))?;
    let task = config["task"]
        .as_str()
        .with_context(|| format!("{}: config.json names no task", run.display()))?
        .to_string();
    if !crate::env::is_gymnasium(&task) || config["algo"] != "sac" {
        bail!(
            "{}: not a SAC run in a Gymnasium environment (task {task}); D4RL's recipe needs one",
            run.display()
        );
    }
    let lines: Vec<ReturnsLine> = crate::metrics::read_jsonl(&run.join("returns.jsonl"))?
        .into_iter()
        .map(serde_json::from_value)
        .collect::<std::result::Result<_, _>>()
        .with_context(|| format!("{}: unreadable returns.jsonl", run.display()))?;
    let load_policy = |path: &Path| -> Result<MlpPolicyFile> { crate::config::load_json(path) };
    let expert = match args.expert {
        ExpertPolicy::Final => load_policy(&run.join(super::sac::POLICY_FILE))?,
        ExpertPolicy::Best => {
            let best = pick_best(&lines)
                .with_context(|| format!("{}: no evaluated checkpoint", run.display()))?;
            load_policy(&checkpoint_file(run, best.checkpoint.as_deref().unwrap()))?
        }
    };
    let (target, medium_rule) = args.medium.target(&task, expert.eval_return)?;
    let medium_line = pick_medium(&lines, target, expert.step).with_context(|| {
        format!(
            "{}: no evaluated checkpoint before the expert's step {} to use as medium: train longer",
            run.display(),
            expert.step
        )
    })?;
    let medium = load_policy(&checkpoint_file(
        run,
        medium_line.checkpoint.as_deref().unwrap(),
    ))?;
    let replay =
        super::sac::StateReplay::read(&crate::checkpoint::dir(run).join(super::sac::REPLAY_FILE))?;
    match args.budget {
        DatasetBudget::Samples(0) => bail!("--samples must be at least 1"),
        DatasetBudget::Episodes(0) => bail!("--episodes must be at least 1"),
        _ => episode_env_seed(args.seed, 2, 0)?,
    };
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("{}: cannot create", args.out.display()))?;

    let expert_rows = rollouts(&task, &expert, args, 1)?;
    let medium_rows = rollouts(&task, &medium, args, 2)?;
    let mut medium_expert = medium_rows.clone();
    medium_expert.extend(&expert_rows);
    let medium_replay = replay_rows(&replay, medium.step as usize);
    let used = |p: &MlpPolicyFile| PolicyUsed {
        step: p.step,
        eval_return: p.eval_return,
    };
    let medium_recipe = format!(
        "the rollouts of the checkpoint before the expert's whose evaluation return is \
         {medium_rule} (return {target:.1}; the data, with action noise, scores lower)"
    );
    let datasets = [
        (
            LEVELS[0],
            &expert_rows,
            vec![used(&expert)],
            match args.expert {
                ExpertPolicy::Final => "the final policy's rollouts",
                ExpertPolicy::Best => "the best evaluated checkpoint's rollouts",
            },
        ),
        (
            LEVELS[1],
            &medium_rows,
            vec![used(&medium)],
            &*medium_recipe,
        ),
        (
            LEVELS[2],
            &medium_expert,
            vec![used(&medium), used(&expert)],
            "medium then expert, concatenated",
        ),
        (
            LEVELS[3],
            &medium_replay,
            vec![used(&medium)],
            "the replay buffer up to the medium checkpoint",
        ),
    ];
    let reference = crate::data::state::d4rl_reference(&task);
    let mut cards = Vec::new();
    for (level, rows, policies, recipe) in datasets {
        let name = dataset_name(&task, level);
        let (file, path) = match args.format {
            DatasetFormat::D4rl => {
                let file = crate::data::catalogue::d4rl_file_name(&name);
                let path = args.out.join(&file);
                write_d4rl_hdf5(&path, rows)?;
                (file, path.with_extension("card.json"))
            }
            DatasetFormat::Minari => {
                let id = format!("vbpr/{}/{level}-v5", crate::env::d4rl_env_name(&task));
                let dir = crate::data::minari_writer::write_minari(
                    &args.out,
                    rows,
                    &crate::data::minari_writer::MinariInfo {
                        dataset_id: &id,
                        env: Some(&task),
                        reference: crate::data::state::d4rl_reference(&task),
                        description: format!(
                            "D4RL's recipe ({level}) on vbpr's SAC run {}",
                            run.display()
                        ),
                    },
                )?;
                (id, dir.join("card.json"))
            }
        };
        let returns = rows.episode_returns();
        let mean = returns.iter().sum::<f64>() / returns.len().max(1) as f64;
        let card = StateDatasetCard {
            name: name.clone(),
            file,
            env: task.clone(),
            level: level.to_string(),
            generator_run: run.display().to_string(),
            policies,
            transitions: rows.len(),
            episodes: returns.len(),
            return_mean: mean,
            return_min: returns.iter().cloned().fold(f64::INFINITY, f64::min),
            return_max: returns.iter().cloned().fold(f64::NEG_INFINITY, f64::max),
            normalized_score_mean: reference.map(|r| crate::data::state::normalized_score(mean, r)),
            action_noise: if level == "medium-replay" {
                f64::NAN
            } else {
                args.noise
            },
            budget: Some(args.budget),
            seed: args.seed,
            recipe: recipe.to_string(),
            vbpr_version: crate::version().to_string(),
        };
        crate::config::write_json(&path, &card)?;
        cards.push(card);
    }
    Ok(cards)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn line(iteration: u64, ret: f64) -> ReturnsLine {
        ReturnsLine {
            iteration,
            eval_return: Some(ret),
            train_return_mean: 0.0,
            train_return_max: 0.0,
            agent_steps: iteration,
            wall_s: 0.0,
            checkpoint: Some(format!("step-{iteration:07}")),
        }
    }

    #[test]
    fn medium_is_the_checkpoint_nearest_its_target() {
        let lines = vec![
            line(10, 100.0),
            line(20, 1900.0),
            line(30, 2100.0),
            line(40, 6000.0),
        ];
        // A target of 2000: 1900 and 2100 are as near; the earlier wins.
        assert_eq!(pick_medium(&lines, 2000.0, 40).unwrap().iteration, 20);
        assert_eq!(pick_medium(&lines, 100.0, 40).unwrap().iteration, 10);
        // Only checkpoints before the expert's step.
        assert_eq!(pick_medium(&lines, 2100.0, 30).unwrap().iteration, 20);
        assert!(pick_medium(&lines, 2000.0, 10).is_none());
        assert!(pick_medium(&[], 10.0, 10).is_none());
    }

    /// The medium level's target return: a third of the expert's, D4RL's medium level for the
    /// environment (HalfCheetah's 40 normalised: −280.18 + 0.4 · 12415.18), or a score given.
    #[test]
    fn the_medium_target_is_d4rls_level_a_third_or_a_score() {
        let (third, rule) = MediumLevel::ThirdOfExpert
            .target("HalfCheetah-v5", 9000.0)
            .unwrap();
        assert_eq!(third, 3000.0);
        assert!(rule.contains("a third"), "{rule}");
        let (d4rl, rule) = MediumLevel::D4rl.target("HalfCheetah-v5", 9000.0).unwrap();
        assert!((d4rl - (-280.178953 + 0.4 * (12135.0 + 280.178953))).abs() < 1e-6);
        assert!(
            rule.contains("D4RL's medium level (40 normalised)"),
            "{rule}"
        );
        let (walker, _) = MediumLevel::D4rl.target("Walker2d-v5", 1.0).unwrap();
        assert!((walker - (1.629008 + 0.6 * (4592.3 - 1.629008))).abs() < 1e-6);
        let (score, _) = "50"
            .parse::<MediumLevel>()
            .unwrap()
            .target("Hopper-v5", 1.0)
            .unwrap();
        assert!((score - (-20.272305 + 0.5 * (3234.3 + 20.272305))).abs() < 1e-6);
        assert!("medium".parse::<MediumLevel>().is_err());
        assert_eq!(
            "third".parse::<MediumLevel>(),
            Ok(MediumLevel::ThirdOfExpert)
        );
    }

    #[test]
    fn the_best_expert_is_the_highest_evaluated_checkpoint() {
        // SAC on Hopper: a dip at the end.
        let mut lines = vec![
            line(10, 100.0),
            line(20, 3100.0),
            line(30, 3100.0),
            line(40, 500.0),
        ];
        assert_eq!(pick_best(&lines).unwrap().iteration, 20);
        lines[1].eval_return = Some(f64::NAN);
        assert_eq!(pick_best(&lines).unwrap().iteration, 30);
        lines[2].checkpoint = None;
        assert_eq!(pick_best(&lines).unwrap().iteration, 40);
        assert!(pick_best(&[]).is_none());
    }

    #[test]
    fn replay_rows_cut_episodes_where_the_next_row_starts_elsewhere() {
        let replay = super::super::sac::StateReplay {
            state_dim: 1,
            action_dim: 1,
            // Episode 1: 0 → 1 → 2 (time limit); episode 2: 10 → 11 (terminal) ; 20 → 21.
            state: vec![0.0, 1.0, 10.0, 20.0],
            next_state: vec![1.0, 2.0, 11.0, 21.0],
            action: vec![0.1; 4],
            reward: vec![1.0, 2.0, 3.0, 4.0],
            discount: vec![1.0, 1.0, 0.0, 1.0],
        };
        let rows = replay_rows(&replay, 4);
        assert_eq!(rows.terminals, vec![0, 0, 1, 0]);
        assert_eq!(rows.timeouts, vec![0, 1, 0, 1]);
        assert_eq!(rows.episode_returns(), vec![3.0, 3.0, 4.0]);
        assert_eq!(replay_rows(&replay, 2).timeouts, vec![0, 1]);
        assert_eq!(
            dataset_name("HalfCheetah-v5", "medium-expert"),
            "halfcheetah-medium-expert-v5"
        );
    }
}
