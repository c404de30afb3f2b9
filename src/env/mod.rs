//! The real environment: DeepMind Control Suite through a Python subprocess (the env server),
//! V-D4RL's distraction settings, episodes and a pool of servers, and the `Policy` trait that
//! acts in them. Evaluation and collection, which need to know every kind of policy, are in
//! `crate::eval`.

pub mod distraction;
pub mod policy;
pub mod reply;
pub mod rollout;
pub mod server;

pub use distraction::{Distraction, DistractionKind, DistractionLevel, DistractionMode};
pub use server::{EnvServer, EnvSpec, Observation, StepResult};

/// The Gymnasium MuJoCo environments the env server hosts (the BPR paper's D4RL half).
pub const GYMNASIUM_ENVS: [&str; 3] = ["HalfCheetah-v5", "Hopper-v5", "Walker2d-v5"];

/// (observation, action) widths of a hosted Gymnasium environment, as Gymnasium 1.x documents
/// its v5 MuJoCo envs with their default arguments (the x position left out of the
/// observation): HalfCheetah 17/6, Hopper 11/3, Walker2d 17/6 — D4RL's v2 datasets have the same.
pub fn gymnasium_dims(env: &str) -> Option<(usize, usize)> {
    match env {
        "HalfCheetah-v5" | "Walker2d-v5" => Some((17, 6)),
        "Hopper-v5" => Some((11, 3)),
        _ => None,
    }
}

/// Whether a task names a Gymnasium environment (`HalfCheetah-v5`) rather than a dm_control
/// one (`cheetah_run`).
pub fn is_gymnasium(task: &str) -> bool {
    GYMNASIUM_ENVS.contains(&task)
}

/// The Gymnasium environment of a D4RL-style name (`halfcheetah`, `halfcheetah-medium-v2`,
/// `mujoco/hopper/expert-v0`), or None.
pub fn gymnasium_env_for(name: &str) -> Option<&'static str> {
    let lower = name.to_ascii_lowercase().replace(['-', '_', '/'], "");
    GYMNASIUM_ENVS
        .iter()
        .find(|id| lower.contains(&d4rl_env_name(id)))
        .copied()
}

/// D4RL's name of a Gymnasium environment: `HalfCheetah-v5` → `halfcheetah`.
pub fn d4rl_env_name(gym_id: &str) -> String {
    gym_id
        .split('-')
        .next()
        .unwrap_or(gym_id)
        .to_ascii_lowercase()
}

/// dm_control `(domain, task)` of a task name such as `cheetah_run` or `ball_in_cup_catch`.
pub fn split_task(name: &str) -> anyhow::Result<(String, String)> {
    for domain in ["ball_in_cup", "point_mass", "manipulator"] {
        if let Some(task) = name.strip_prefix(domain).and_then(|r| r.strip_prefix('_')) {
            return Ok((domain.to_string(), task.to_string()));
        }
    }
    match name.split_once('_') {
        Some((d, t)) if !d.is_empty() && !t.is_empty() => Ok((d.to_string(), t.to_string())),
        _ => anyhow::bail!("task '{name}' is not of the form <domain>_<task> (e.g. cheetah_run)"),
    }
}

/// V-D4RL renders camera 0, except quadruped (camera 2).
pub fn default_camera(domain: &str) -> i64 {
    if domain == "quadruped" {
        2
    } else {
        0
    }
}
