//! State datasets, the BPR paper's D4RL half: D4RL HDF5 files and Minari datasets, read into
//! one table of transitions (s, a, r, s', done) built the way `d4rl.qlearning_dataset` builds
//! them, with the D4RL normalised score of the environment they came from.
//!
//! - **D4RL** (`halfcheetah_medium_expert-v2.hdf5`): flat arrays `observations` (N, d),
//!   `actions` (N, a), `rewards` (N,), `terminals` (N,), `timeouts` (N,) (optional
//!   `next_observations` is not read: `qlearning_dataset` takes the next row). Row i gives the
//!   transition (obs[i], act[i], rew[i], obs[i+1], terminals[i]) for i < N − 1, except that a row
//!   at a timeout is dropped (its next row starts another episode); a terminal row is kept with
//!   done = 1. Without `timeouts`, an episode is cut every 1000 steps, as `qlearning_dataset`
//!   does.
//! - **Minari** (`<id>/data/main_data.hdf5` + `metadata.json`): one group `episode_<i>` per
//!   episode with `observations` (T+1, d), `actions` (T, a), `rewards`, `terminations`,
//!   `truncations` (T,); every step is a transition (the next observation is stored), done =
//!   termination. `metadata.json`'s `ref_min_score` / `ref_max_score`, when present, are the
//!   normalised score's reference returns.

use super::catalogue::{check_minari_id, state_dataset_candidates, Source};
use anyhow::{anyhow, bail, Context, Result};
use hdf5_pure::{Dataset, File};
use std::path::{Path, PathBuf};

/// Where a state dataset came from.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum StateFormat {
    D4rl,
    Minari,
}

/// D4RL's reference returns for the normalised score, 100·(R − random)/(expert − random)
/// (D4RL `infos.py`, `REF_MIN_SCORE` / `REF_MAX_SCORE` of the gym MuJoCo v2 tasks).
pub const D4RL_REFERENCE: [(&str, f64, f64); 3] = [
    ("halfcheetah", -280.178953, 12135.0),
    ("hopper", -20.272305, 3234.3),
    ("walker2d", 1.629008, 4592.3),
];

/// The reference (random, expert) returns of an environment named like `halfcheetah…`,
/// `HalfCheetah-v5` or `mujoco/walker2d/…`.
pub fn d4rl_reference(env: &str) -> Option<(f64, f64)> {
    let lower = env.to_ascii_lowercase().replace(['-', '_', '/'], "");
    D4RL_REFERENCE
        .iter()
        .find(|(name, _, _)| lower.contains(name))
        .map(|&(_, lo, hi)| (lo, hi))
}

/// D4RL's normalised score of a return.
pub fn normalized_score(ret: f64, (lo, hi): (f64, f64)) -> f64 {
    100.0 * (ret - lo) / (hi - lo)
}

/// Transitions of a state dataset, row-major.
#[derive(Clone, Debug)]
pub struct StateDataset {
    pub path: PathBuf,
    pub format: StateFormat,
    /// The environment, as the file names it (`halfcheetah`, or Minari's env id).
    pub env: String,
    pub obs_dim: usize,
    pub action_dim: usize,
    pub observations: Vec<f32>,
    pub actions: Vec<f32>,
    pub rewards: Vec<f32>,
    pub next_observations: Vec<f32>,
    /// 1 where the episode terminated (no bootstrap), else 0.
    pub dones: Vec<f32>,
    /// Undiscounted return of every episode (the whole episode, dropped rows included).
    pub episode_returns: Vec<f64>,
    /// (random, expert) reference returns: the dataset's own (Minari) or D4RL's.
    pub reference: Option<(f64, f64)>,
}

fn open(path: &Path) -> Result<File> {
    File::open(path).map_err(|e| {
        anyhow!(
            "{}: not a readable HDF5 file, corrupt or truncated ({e})",
            path.display()
        )
    })
}

/// A numeric dataset as f64 values with its shape (bool arrays, which h5py stores as an enum
/// of int8, read as 0/1).
fn read(
    path: &Path,
    ds: Result<Dataset, hdf5_pure::Error>,
    key: &str,
) -> Result<(Vec<f64>, Vec<usize>)> {
    let ds = ds.map_err(|e| {
        anyhow!(
            "{}: missing or unreadable dataset '{key}' ({e})",
            path.display()
        )
    })?;
    let shape: Vec<usize> = ds
        .shape()
        .map_err(|e| anyhow!("{}: cannot read the shape of '{key}' ({e})", path.display()))?
        .into_iter()
        .map(|d| d as usize)
        .collect();
    crate::data::shard::declared_fits(path, key, &shape)?;
    let values = match ds.read::<f64>() {
        Ok(v) => v,
        Err(_) => ds
            .read::<u8>()
            .map(|v| v.into_iter().map(f64::from).collect())
            .map_err(|e| {
                anyhow!(
                    "{}: cannot read '{key}': corrupt, truncated or not numeric ({e})",
                    path.display()
                )
            })?,
    };
    let n: usize = shape.iter().product();
    if values.len() != n {
        bail!(
            "{}: '{key}' holds {} values for shape {shape:?}: truncated",
            path.display(),
            values.len()
        );
    }
    Ok((values, shape))
}

/// A (rows, width) matrix of finite values.
fn matrix(
    path: &Path,
    file: &File,
    key: &str,
    rows: Option<usize>,
) -> Result<(Vec<f32>, usize, usize)> {
    let (v, shape) = read(path, file.dataset(key), key)?;
    let [n, width] = shape[..] else {
        bail!(
            "{}: '{key}' has shape {shape:?}; expected (N, dim)",
            path.display()
        );
    };
    if rows.is_some_and(|r| r != n) || width == 0 {
        bail!(
            "{}: '{key}' has shape {shape:?}; expected {} rows",
            path.display(),
            rows.map_or("some".into(), |r| r.to_string())
        );
    }
    finite(path, key, &v)?;
    Ok((v.into_iter().map(|x| x as f32).collect(), n, width))
}

/// A dataset's shape, read from its header (no data).
fn shape_of(path: &Path, file: &File, key: &str) -> Result<Vec<usize>> {
    let ds = file.dataset(key).map_err(|e| {
        anyhow!(
            "{}: missing or unreadable dataset '{key}' ({e})",
            path.display()
        )
    })?;
    Ok(ds
        .shape()
        .map_err(|e| anyhow!("{}: cannot read the shape of '{key}' ({e})", path.display()))?
        .into_iter()
        .map(|d| d as usize)
        .collect())
}

/// Stop before reading `rows` transitions of `obs_dim`-d states and `action_dim`-d actions if
/// they need more memory than the limit (`--max-memory`, else what is available): the loaded
/// states, next states, actions and three per-row columns as f32, plus the f64 copy of the
/// largest array that the reader goes through.
fn check_memory(path: &Path, rows: usize, obs_dim: usize, action_dim: usize) -> Result<()> {
    let kept = rows * (2 * obs_dim + action_dim + 3) * 4;
    let read_buffer = rows * obs_dim.max(action_dim) * 8;
    super::memory::check(
        &path.display().to_string(),
        (kept + read_buffer) as u64,
        &format!("{rows} transitions of {obs_dim}-d states and {action_dim}-d actions"),
    )
}

/// A per-row column, shape (N,) or (N, 1).
fn column(path: &Path, file: &File, key: &str, rows: usize) -> Result<Vec<f64>> {
    let (v, shape) = read(path, file.dataset(key), key)?;
    if !(shape == [rows] || shape == [rows, 1]) {
        bail!(
            "{}: '{key}' has shape {shape:?}; expected ({rows},) to match 'observations'",
            path.display()
        );
    }
    finite(path, key, &v)?;
    Ok(v)
}

fn finite(path: &Path, key: &str, v: &[f64]) -> Result<()> {
    if let Some(i) = v.iter().position(|x| !x.is_finite()) {
        bail!(
            "{}: '{key}' has a non-finite value at index {i}",
            path.display()
        );
    }
    Ok(())
}

impl StateDataset {
    pub fn len(&self) -> usize {
        self.rewards.len()
    }

    pub fn is_empty(&self) -> bool {
        self.rewards.is_empty()
    }

    /// Load a D4RL file (`*.hdf5`) or a Minari dataset directory (or its `main_data.hdf5`).
    pub fn load(path: &Path) -> Result<Self> {
        let minari_file = if path.is_dir() {
            [
                path.join("data/main_data.hdf5"),
                path.join("main_data.hdf5"),
            ]
            .into_iter()
            .find(|p| p.is_file())
        } else if path.file_name().is_some_and(|n| n == "main_data.hdf5") {
            Some(path.to_path_buf())
        } else {
            None
        };
        match minari_file {
            Some(f) => Self::load_minari(&f),
            None if path.is_dir() => bail!(
                "{}: no Minari data/main_data.hdf5 in this directory",
                path.display()
            ),
            None => Self::load_d4rl(path),
        }
    }

    /// `d4rl.qlearning_dataset`'s transitions of a D4RL file.
    pub fn load_d4rl(path: &Path) -> Result<Self> {
        let file = open(path)?;
        let (obs_shape, act_shape) = (
            shape_of(path, &file, "observations")?,
            shape_of(path, &file, "actions")?,
        );
        if let ([n, d], [_, a]) = (&obs_shape[..], &act_shape[..]) {
            check_memory(path, *n, *d, *a)?;
        }
        let (obs, n, d) = matrix(path, &file, "observations", None)?;
        let (act, _, a) = matrix(path, &file, "actions", Some(n))?;
        let rewards = column(path, &file, "rewards", n)?;
        let terminals = column(path, &file, "terminals", n)?;
        let names = file.root().datasets().unwrap_or_default();
        let timeouts = if names.iter().any(|k| k == "timeouts") {
            Some(column(path, &file, "timeouts", n)?)
        } else {
            None
        };
        let mut out = Self::empty(path, StateFormat::D4rl, d, a);
        out.env = path
            .file_name()
            .map(|f| {
                f.to_string_lossy()
                    .split(['_', '-'])
                    .next()
                    .unwrap_or("")
                    .to_string()
            })
            .unwrap_or_default();
        out.reference = d4rl_reference(&out.env);
        let mut step = 0usize;
        let mut ret = 0.0;
        for i in 0..n {
            ret += rewards[i];
            let terminal = terminals[i] != 0.0;
            let end = match &timeouts {
                Some(t) => t[i] != 0.0,
                None => step == 999,
            };
            if terminal || end || i + 1 == n {
                out.episode_returns.push(ret);
                ret = 0.0;
            }
            if i + 1 == n {
                break;
            }
            if end {
                // The next row starts another episode: no transition from this one.
                step = 0;
                continue;
            }
            out.push(
                &obs[i * d..][..d],
                &act[i * a..][..a],
                rewards[i],
                &obs[(i + 1) * d..][..d],
                terminal,
            );
            // As `qlearning_dataset` counts: a terminal resets the count to 0 before its
            // increment, so the next episode starts at 1 (only matters without `timeouts`).
            step = if terminal { 1 } else { step + 1 };
        }
        Ok(out)
    }

    /// A Minari dataset's transitions, episode by episode in index order.
    pub fn load_minari(file_path: &Path) -> Result<Self> {
        let file = open(file_path)?;
        let groups = file.root().groups().map_err(|e| {
            anyhow!(
                "{}: cannot list episodes, corrupt or truncated ({e})",
                file_path.display()
            )
        })?;
        let mut episodes: Vec<(usize, String)> = groups
            .into_iter()
            .filter_map(|g| {
                g.strip_prefix("episode_")
                    .and_then(|i| i.parse().ok())
                    .map(|i| (i, g))
            })
            .collect();
        episodes.sort();
        if episodes.is_empty() {
            bail!(
                "{}: no episode_<i> groups (not a Minari dataset)",
                file_path.display()
            );
        }
        // The whole dataset's size from the episodes' headers, before reading any of it.
        let (mut rows, mut dims) = (0usize, (0usize, 0usize));
        for (_, g) in &episodes {
            let obs = shape_of(file_path, &file, &format!("{g}/observations"))?;
            let act = shape_of(file_path, &file, &format!("{g}/actions"))?;
            if let ([n, d], [_, a]) = (&obs[..], &act[..]) {
                rows += n.saturating_sub(1);
                dims = (*d, *a);
            }
        }
        check_memory(file_path, rows, dims.0, dims.1)?;
        let mut out: Option<Self> = None;
        for (_, g) in &episodes {
            let key = |k: &str| format!("{g}/{k}");
            let (obs, rows, d) = matrix(file_path, &file, &key("observations"), None)?;
            let steps = rows.saturating_sub(1);
            let (act, _, a) = matrix(file_path, &file, &key("actions"), Some(steps))?;
            let rewards = column(file_path, &file, &key("rewards"), steps)?;
            let terms = column(file_path, &file, &key("terminations"), steps)?;
            column(file_path, &file, &key("truncations"), steps)?;
            let ds = out.get_or_insert_with(|| Self::empty(file_path, StateFormat::Minari, d, a));
            if ds.obs_dim != d || ds.action_dim != a {
                bail!(
                    "{}: {g} has {d}-d observations and {a}-d actions, the first episode {} and {}",
                    file_path.display(),
                    ds.obs_dim,
                    ds.action_dim
                );
            }
            for t in 0..steps {
                ds.push(
                    &obs[t * d..][..d],
                    &act[t * a..][..a],
                    rewards[t],
                    &obs[(t + 1) * d..][..d],
                    terms[t] != 0.0,
                );
            }
            ds.episode_returns.push(rewards.iter().sum());
        }
        let mut ds = out.expect("at least one episode");
        let dir = file_path.parent().unwrap_or(Path::new("."));
        let meta = [dir.join("metadata.json"), dir.join("../metadata.json")]
            .into_iter()
            .find(|p| p.is_file());
        if let Some(meta) = meta {
            let v: serde_json::Value = crate::config::load_json(&meta)?;
            let spec = v.get("env_spec").and_then(|s| match s {
                serde_json::Value::String(text) => {
                    serde_json::from_str::<serde_json::Value>(text).ok()
                }
                other => Some(other.clone()),
            });
            if let Some(id) = spec
                .as_ref()
                .and_then(|s| s.get("id"))
                .and_then(|i| i.as_str())
            {
                ds.env = id.to_string();
            }
            let (lo, hi) = (v.get("ref_min_score"), v.get("ref_max_score"));
            if let (Some(lo), Some(hi)) = (lo.and_then(|x| x.as_f64()), hi.and_then(|x| x.as_f64()))
            {
                ds.reference = Some((lo, hi));
            }
        }
        if ds.env.is_empty() {
            ds.env = dir
                .ancestors()
                .filter_map(|p| p.file_name())
                .map(|n| n.to_string_lossy().to_string())
                .find(|n| d4rl_reference(n).is_some())
                .unwrap_or_default();
        }
        if ds.reference.is_none() {
            ds.reference = d4rl_reference(&ds.env);
        }
        Ok(ds)
    }

    fn empty(path: &Path, format: StateFormat, obs_dim: usize, action_dim: usize) -> Self {
        StateDataset {
            path: path.to_path_buf(),
            format,
            env: String::new(),
            obs_dim,
            action_dim,
            observations: Vec::new(),
            actions: Vec::new(),
            rewards: Vec::new(),
            next_observations: Vec::new(),
            dones: Vec::new(),
            episode_returns: Vec::new(),
            reference: None,
        }
    }

    fn push(&mut self, obs: &[f32], act: &[f32], reward: f64, next: &[f32], done: bool) {
        self.observations.extend_from_slice(obs);
        self.actions.extend_from_slice(act);
        self.rewards.push(reward as f32);
        self.next_observations.extend_from_slice(next);
        self.dones.push(if done { 1.0 } else { 0.0 });
    }

    /// Per-dimension mean and standard deviation of the observations, the std plus 1e-3 (TD3+BC's
    /// state normalisation, as the BPR authors' state code applies it).
    pub fn normalizer(&self) -> (Vec<f32>, Vec<f32>) {
        let (n, d) = (self.len().max(1) as f64, self.obs_dim);
        let mut mean = vec![0f64; d];
        for row in self.observations.chunks_exact(d) {
            for (m, &x) in mean.iter_mut().zip(row) {
                *m += x as f64;
            }
        }
        mean.iter_mut().for_each(|m| *m /= n);
        let mut var = vec![0f64; d];
        for row in self.observations.chunks_exact(d) {
            for ((v, &x), m) in var.iter_mut().zip(row).zip(&mean) {
                *v += (x as f64 - m).powi(2);
            }
        }
        (
            mean.iter().map(|&m| m as f32).collect(),
            var.iter()
                .map(|&v| ((v / n).sqrt() + 1e-3) as f32)
                .collect(),
        )
    }
}

/// A D4RL file's rows as written (not `qlearning_dataset`'s transitions): what `vbpr convert`
/// turns into a Minari dataset. Needs `next_observations` (an episode's last next state is in
/// no other row) and reads `timeouts` where present.
pub fn read_d4rl_rows(path: &Path) -> Result<super::state_writer::D4rlRows> {
    let file = open(path)?;
    let (obs_shape, act_shape) = (
        shape_of(path, &file, "observations")?,
        shape_of(path, &file, "actions")?,
    );
    if let ([n, d], [_, a]) = (&obs_shape[..], &act_shape[..]) {
        check_memory(path, *n, *d, *a)?;
    }
    let (obs, n, d) = matrix(path, &file, "observations", None)?;
    let names = file.root().datasets().unwrap_or_default();
    if !names.iter().any(|k| k == "next_observations") {
        bail!(
            "{}: no 'next_observations': the last state of each episode is in no row, so it \
             cannot be converted",
            path.display()
        );
    }
    let (next, _, _) = matrix(path, &file, "next_observations", Some(n))?;
    let (act, _, a) = matrix(path, &file, "actions", Some(n))?;
    let rewards = column(path, &file, "rewards", n)?;
    let terminals = column(path, &file, "terminals", n)?;
    let timeouts = if names.iter().any(|k| k == "timeouts") {
        column(path, &file, "timeouts", n)?
    } else {
        vec![0.0; n]
    };
    let mut rows = super::state_writer::D4rlRows::new(d, a);
    for i in 0..n {
        rows.push(
            &obs[i * d..][..d],
            &act[i * a..][..a],
            rewards[i],
            &next[i * d..][..d],
            terminals[i] != 0.0,
            timeouts[i] != 0.0,
        );
    }
    Ok(rows)
}

/// Resolve and load a state dataset, or a one-line error listing where it was looked for.
pub fn load_state_dataset(name: &str, data_dir: Option<&Path>) -> Result<StateDataset> {
    let candidates = state_dataset_candidates(name, data_dir);
    let found = candidates.iter().find(|p| p.exists()).with_context(|| {
        let tried: Vec<String> = candidates.iter().map(|p| p.display().to_string()).collect();
        let fetch = match Source::of(name) {
            Ok(Source::D4rl) => {
                format!("; `vbpr download --dataset {name}` fetches it from D4RL's host")
            }
            Ok(Source::Minari) if check_minari_id(name).is_ok() => {
                format!("; `vbpr download --dataset {name}` fetches it from Minari's remote")
            }
            _ => String::new(),
        };
        format!(
            "state dataset '{name}' not found (looked at {}; see datasets.md){fetch}",
            tried.join(", ")
        )
    })?;
    StateDataset::load(found)
}
