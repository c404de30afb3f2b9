//! Episodes in the env server, and a pool of servers that runs many jobs in parallel. Each
//! episode gets its own environment seed (`crate::rng::env_seed`), so results do not depend on
//! how many workers ran them or in which order.

use super::policy::{FrameStack, Policy, PolicyInput};
use super::server::{EnvServer, EnvSpec, ServerLost};
use crate::data::writer::EpisodeRows;
use anyhow::{anyhow, Result};
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::mpsc;

/// Agent steps in a full DMC episode: 1000 physics steps at action repeat 2.
pub const FULL_EPISODE_STEPS: usize = 500;

#[derive(Clone, Debug)]
pub struct Rollout {
    pub episode_return: f64,
    /// Agent steps taken.
    pub length: usize,
    /// The episode as V-D4RL rows (reset row first), when recording.
    pub rows: Option<EpisodeRows>,
}

/// Run one episode from reset until the environment ends it or `max_steps` agent steps.
pub fn run_episode(
    server: &mut EnvServer,
    policy: &mut dyn Policy,
    max_steps: usize,
    record: bool,
) -> Result<Rollout> {
    let a = server.info.action_dim;
    let mut obs = server.reset()?;
    let mut stack = FrameStack::new(3);
    let mut rows = record.then(EpisodeRows::default);
    let first = obs.frame.clone().unwrap_or_default();
    stack.reset(&first);
    if let Some(r) = rows.as_mut() {
        r.frames.extend_from_slice(&first);
        r.actions.extend(std::iter::repeat_n(0.0, a));
        r.rewards.push(0.0);
        r.discounts.push(1.0);
    }
    let (mut ret, mut length) = (0.0, 0);
    while length < max_steps {
        let action = policy.act(&PolicyInput {
            frames: &stack,
            state: &obs.state,
        })?;
        let step = server.step(&action)?;
        length += 1;
        ret += step.reward;
        if let Some(frame) = &step.obs.frame {
            stack.push(frame);
        }
        if let Some(r) = rows.as_mut() {
            r.frames
                .extend_from_slice(step.obs.frame.as_deref().unwrap_or_default());
            r.actions.extend_from_slice(&action);
            r.rewards.push(step.reward as f32);
            r.discounts.push(step.discount as f32);
        }
        obs = step.obs;
        if step.last {
            break;
        }
    }
    Ok(Rollout {
        episode_return: ret,
        length,
        rows,
    })
}

/// Run `jobs` on `workers` env servers, each worker keeping its own state `S` (e.g. a
/// policy) across jobs. `spec_of(job)` says which environment a job needs (a server is
/// re-initialised between jobs), `describe(job)` names it in errors (task and episode);
/// `done(index, result)` is called on this thread as each job
/// finishes, so results reach disk as they come. The first error stops the pool (running jobs
/// finish or fail) and is returned after `done` has seen every result that came before it.
pub fn run_jobs<J: Sync, S, T: Send>(
    jobs: &[J],
    workers: usize,
    spec_of: impl Fn(&J) -> EnvSpec + Sync,
    describe: impl Fn(&J) -> String + Sync,
    worker_state: impl Fn() -> S + Sync,
    work: impl Fn(&mut S, &mut EnvServer, &J) -> Result<T> + Sync,
    mut done: impl FnMut(usize, T) -> Result<()>,
) -> Result<()> {
    let next = AtomicUsize::new(0);
    let stop = AtomicBool::new(false);
    let (tx, rx) = mpsc::channel::<(usize, Result<T>)>();
    std::thread::scope(|scope| -> Result<()> {
        for _ in 0..workers.max(1).min(jobs.len().max(1)) {
            let tx = tx.clone();
            let (next, stop, spec_of, describe, worker_state, work) =
                (&next, &stop, &spec_of, &describe, &worker_state, &work);
            scope.spawn(move || {
                let mut server: Option<EnvServer> = None;
                let mut restarted = false;
                let mut state = worker_state();
                loop {
                    if stop.load(Ordering::Relaxed) {
                        break;
                    }
                    let i = next.fetch_add(1, Ordering::Relaxed);
                    if i >= jobs.len() {
                        break;
                    }
                    let attempt = |server: &mut Option<EnvServer>, state: &mut S| -> Result<T> {
                        let spec = spec_of(&jobs[i]);
                        match server.as_mut() {
                            Some(s) => s.reinit(&spec)?,
                            None => *server = Some(EnvServer::spawn(&spec)?),
                        }
                        work(state, server.as_mut().unwrap(), &jobs[i])
                    };
                    let mut result = attempt(&mut server, &mut state);
                    // A server that died or hung is restarted once per worker, and the job
                    // replayed from its start (episodes are seeded, so the replay is the same).
                    // A stop asked for by a signal is not a lost server: no restart, and the
                    // stop's own error goes up unchanged (vbpr exits 75 on it).
                    let stopping = crate::interrupt::requested().is_some();
                    if let Err(e) = &result {
                        if e.downcast_ref::<ServerLost>().is_some() && !stopping {
                            server = None;
                            let what = describe(&jobs[i]);
                            if restarted {
                                result = Err(anyhow!("{what}: {e:#} (again, after one restart)"));
                            } else {
                                restarted = true;
                                eprintln!(
                                    "warning: {what}: {e:#}; restarting it once and replaying"
                                );
                                result = attempt(&mut server, &mut state).map_err(|e2| {
                                    if e2.is::<crate::interrupt::Interrupted>() {
                                        e2
                                    } else {
                                        anyhow!("{what}: {e2:#} (after one restart)")
                                    }
                                });
                            }
                        }
                    }
                    let failed = result.is_err();
                    if tx.send((i, result)).is_err() || failed {
                        break;
                    }
                }
                if let Some(s) = server {
                    let _ = s.close();
                }
            });
        }
        drop(tx);
        let mut first_error = None;
        // This thread may be a pool worker (`on_compute_threads`), and the workers' policies
        // use rayon: wait without blocking the pool.
        while let Some((i, result)) = crate::device::recv_helping_pool(&rx) {
            match result {
                Ok(value) if first_error.is_none() => {
                    if let Err(e) = done(i, value) {
                        stop.store(true, Ordering::Relaxed);
                        first_error = Some(e);
                    }
                }
                Ok(_) => {}
                Err(e) => {
                    stop.store(true, Ordering::Relaxed);
                    first_error.get_or_insert(e);
                }
            }
        }
        first_error.map_or(Ok(()), Err)
    })
    // One flat line for a failure; a stop keeps its type (vbpr exits 75 on it).
    .map_err(|e| {
        if e.is::<crate::interrupt::Interrupted>() {
            e
        } else {
            anyhow!("{e:#}")
        }
    })
}
