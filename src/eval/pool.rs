//! Episodes of one policy on a pool of env servers: the policy is built once per worker and
//! told each episode's index before it starts, so stochastic policies are reproducible whatever
//! worker runs the episode.

use super::policy_spec::PolicySpec;
use crate::env::policy::Policy;
use crate::env::rollout::{run_episode, run_jobs, Rollout};
use crate::env::EnvSpec;
use anyhow::Result;

/// How the pool plays: the policy and its seed, the episode length and whether to record rows.
pub struct Play<'a> {
    pub workers: usize,
    pub policy: &'a PolicySpec,
    pub policy_seed: u64,
    pub max_steps: usize,
    pub record: bool,
}

/// Run one episode per job: `spec_of(job)` is its environment, `episode_of(job)` its index;
/// `done(index, rollout)` sees each result as it comes, on this thread.
pub fn run_pool<J: Sync>(
    jobs: &[J],
    play: &Play,
    spec_of: impl Fn(&J) -> EnvSpec + Sync,
    episode_of: impl Fn(&J) -> u64 + Sync,
    done: impl FnMut(usize, Rollout) -> Result<()>,
) -> Result<()> {
    run_jobs(
        jobs,
        play.workers,
        &spec_of,
        |job| format!("{} episode {}", spec_of(job).task, episode_of(job)),
        || None::<Box<dyn Policy>>,
        |pol, server, job| {
            if pol.is_none() {
                *pol = Some(play.policy.build(server.info.action_dim)?);
            }
            let p = pol.as_mut().expect("built above");
            p.begin_episode(play.policy_seed, episode_of(job));
            run_episode(server, p.as_mut(), play.max_steps, play.record)
        },
        done,
    )
}
