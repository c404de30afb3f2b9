//! The catalogue of the datasets vbpr knows by name: which source a name belongs to (V-D4RL,
//! D4RL, Minari), the host and repo it comes from, and the folders and file names it is kept
//! under locally. The readers (`state`, `names`) and `vbpr download` both read it, so neither
//! imports the other.

use super::names::{data_root, name_to_relative, DistractionLevel, Level, TASKS};
use anyhow::{bail, Result};
use std::path::{Path, PathBuf};

/// Where a dataset comes from, as `vbpr download --list` takes it.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum)]
#[value(rename_all = "kebab-case")]
pub enum Source {
    /// V-D4RL's pixel datasets on the Hugging Face hub (`conglu/vd4rl`).
    #[value(name = "v-d4rl")]
    VD4rl,
    /// D4RL's gym MuJoCo v2 files from D4RL's own host.
    D4rl,
    /// Minari datasets from Minari's remote (`$MINARI_REMOTE`).
    Minari,
}

impl Source {
    pub const ALL: [Source; 3] = [Source::VD4rl, Source::D4rl, Source::Minari];

    pub fn name(self) -> &'static str {
        match self {
            Source::VD4rl => "v-d4rl",
            Source::D4rl => "d4rl",
            Source::Minari => "minari",
        }
    }

    /// The source a dataset name belongs to, by its shape: D4RL's names, Minari's
    /// `namespace/env/name-vN` ids, V-D4RL's `<task>_<level>[_64px]` names.
    pub fn of(name: &str) -> Result<Source> {
        if d4rl_names().iter().any(|n| n == name) {
            return Ok(Source::D4rl);
        }
        if name.contains('/') {
            return Ok(Source::Minari);
        }
        if name_to_relative(name).is_ok() {
            return Ok(Source::VD4rl);
        }
        let known: Vec<String> = d4rl_names()
            .into_iter()
            .chain(vd4rl_known_names())
            .collect();
        bail!(
            "no dataset named '{name}'; closest: {} (`vbpr download --list`)",
            closest(name, &known, 3).join(", ")
        )
    }
}

// --- D4RL: names, host, file names, local folder

/// D4RL's own host for the gym MuJoCo v2 files (`d4rl/infos.py`, `DATASET_URLS`).
pub const D4RL_BASE_URL: &str = "http://rail.eecs.berkeley.edu/datasets/offline_rl/gym_mujoco_v2";

const D4RL_ENVS: [&str; 4] = ["halfcheetah", "hopper", "walker2d", "ant"];
const D4RL_LEVELS: [&str; 6] = [
    "random",
    "medium",
    "expert",
    "medium-replay",
    "medium-expert",
    "full-replay",
];

/// Every D4RL gym MuJoCo v2 name (`halfcheetah-medium-expert-v2`, …).
pub fn d4rl_names() -> Vec<String> {
    D4RL_ENVS
        .iter()
        .flat_map(|e| D4RL_LEVELS.iter().map(move |l| format!("{e}-{l}-v2")))
        .collect()
}

/// The D4RL host: `$VBPR_D4RL_URL` (a mirror, a test's server) or D4RL's own.
pub fn d4rl_base_url() -> String {
    std::env::var("VBPR_D4RL_URL").unwrap_or_else(|_| D4RL_BASE_URL.to_string())
}

/// Where D4RL's own tools keep their files: `$D4RL_DATASET_DIR`, else `~/.d4rl/datasets`.
pub fn d4rl_dataset_dir() -> PathBuf {
    match std::env::var_os("D4RL_DATASET_DIR").filter(|v| !v.is_empty()) {
        Some(d) => PathBuf::from(d),
        None => std::env::var_os("HOME")
            .map(PathBuf::from)
            .unwrap_or_default()
            .join(".d4rl/datasets"),
    }
}

/// A D4RL dataset name (`halfcheetah-medium-expert-v2`) as D4RL's file name
/// (`halfcheetah_medium_expert-v2.hdf5`): dashes before the version become underscores.
pub fn d4rl_file_name(name: &str) -> String {
    match name.rsplit_once("-v") {
        Some((stem, v)) if v.chars().all(|c| c.is_ascii_digit()) => {
            format!("{}-v{v}.hdf5", stem.replace('-', "_"))
        }
        _ => format!("{}.hdf5", name.replace('-', "_")),
    }
}

// --- Minari: remote, id syntax, local folder

/// Minari's default remote.
pub const MINARI_REMOTE: &str = "hf://farama-minari";

/// The hub organisation of `$MINARI_REMOTE` (else Minari's default). Minari's older `gcp://`
/// remotes are not downloadable by vbpr: a one-line error says so.
pub fn minari_remote_org() -> Result<String> {
    let remote = std::env::var("MINARI_REMOTE")
        .ok()
        .filter(|v| !v.is_empty())
        .unwrap_or_else(|| MINARI_REMOTE.to_string());
    match remote.split_once("://") {
        Some(("hf", org)) if !org.is_empty() => Ok(org.trim_matches('/').to_string()),
        _ => bail!(
            "$MINARI_REMOTE={remote}: vbpr downloads from Hugging Face remotes (hf://<org>, \
             Minari's default {MINARI_REMOTE}) only"
        ),
    }
}

/// Where Minari keeps datasets: `$MINARI_DATASETS_PATH`, else `~/.minari/datasets`.
pub fn minari_root() -> PathBuf {
    std::env::var_os("MINARI_DATASETS_PATH")
        .filter(|v| !v.is_empty())
        .map(PathBuf::from)
        .unwrap_or_else(|| {
            std::env::var_os("HOME")
                .map(PathBuf::from)
                .unwrap_or_default()
                .join(".minari/datasets")
        })
}

/// `namespace/env/name-vN`: Minari's dataset ids.
pub fn check_minari_id(id: &str) -> Result<()> {
    let ok = id.split('/').count() >= 2
        && id.split('/').all(|p| {
            !p.is_empty()
                && p.chars()
                    .all(|c| c.is_ascii_alphanumeric() || "-_.".contains(c))
        })
        && id
            .rsplit_once("-v")
            .is_some_and(|(_, v)| !v.is_empty() && v.bytes().all(|b| b.is_ascii_digit()));
    if !ok {
        bail!("'{id}': not a Minari dataset id (namespace/env/name-vN, e.g. vbpr/halfcheetah/medium-expert-v5)");
    }
    Ok(())
}

// --- V-D4RL: the hub repo and the names it ships

/// The hub's dataset repo of V-D4RL.
pub const VD4RL_REPO: &str = "conglu/vd4rl";
/// The folder of that repo that holds V-D4RL's data root.
pub const VD4RL_REPO_ROOT: &str = "vd4rl";

/// The V-D4RL names `vbpr` takes for the folders V-D4RL ships (for the closest names when one is
/// mistyped; `--list v-d4rl` asks the hub).
pub fn vd4rl_known_names() -> Vec<String> {
    let mut out = Vec::new();
    for task in TASKS {
        for level in Level::ALL {
            out.push(format!("{task}_{level}"));
            out.push(format!("{task}_{level}_64px"));
        }
    }
    for level in DistractionLevel::ALL {
        out.push(format!(
            "distracting_cheetah_medium_expert_{}",
            level.name()
        ));
        out.push(format!(
            "distracting_walker_walk_random_{}_64px",
            level.name()
        ));
    }
    out
}

// --- Where a state dataset is looked for

/// Where a state dataset named `name` is looked for, in order: a path given directly; under
/// the data root (`--data-dir`, `$VBPR_DATA_DIR`); then where D4RL's and Minari's own tools keep
/// them — `$D4RL_DATASET_DIR` (else `~/.d4rl/datasets`) for D4RL names, `$MINARI_DATASETS_PATH`
/// (else `~/.minari/datasets`) for Minari ids (`mujoco/halfcheetah/expert-v0`).
pub fn state_dataset_candidates(name: &str, data_dir: Option<&Path>) -> Vec<PathBuf> {
    let root = data_root(data_dir);
    let mut out = vec![PathBuf::from(name)];
    if name.contains('/') {
        out.push(root.join(name));
        out.push(minari_root().join(name));
    } else {
        let file = d4rl_file_name(name);
        out.push(root.join(&file));
        out.push(root.join("d4rl").join(&file));
        out.push(d4rl_dataset_dir().join(&file));
    }
    out
}

/// The `n` names of `known` closest to `name` (edit distance; ties in `known`'s order).
pub fn closest(name: &str, known: &[String], n: usize) -> Vec<String> {
    let mut by: Vec<(usize, usize, &String)> = known
        .iter()
        .enumerate()
        .map(|(i, k)| (edit_distance(k, name), i, k))
        .collect();
    by.sort();
    by.into_iter().take(n).map(|(_, _, k)| k.clone()).collect()
}

/// Levenshtein distance, for the closest names.
fn edit_distance(a: &str, b: &str) -> usize {
    let b: Vec<char> = b.chars().collect();
    let mut row: Vec<usize> = (0..=b.len()).collect();
    for (i, ca) in a.chars().enumerate() {
        let mut prev = row[0];
        row[0] = i + 1;
        for (j, cb) in b.iter().enumerate() {
            let cur = row[j + 1];
            row[j + 1] = (prev + usize::from(ca != *cb)).min(row[j] + 1).min(cur + 1);
            prev = cur;
        }
    }
    row[b.len()]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_go_to_their_source_and_unknown_ones_name_the_closest() {
        assert_eq!(
            Source::of("halfcheetah-medium-expert-v2").unwrap(),
            Source::D4rl
        );
        assert_eq!(
            Source::of("mujoco/halfcheetah/expert-v0").unwrap(),
            Source::Minari
        );
        assert_eq!(
            Source::of("cheetah_run_medium_expert").unwrap(),
            Source::VD4rl
        );
        assert_eq!(
            Source::of("distracting_walker_walk_random_hard_64px").unwrap(),
            Source::VD4rl
        );
        let err = Source::of("cheetah_rn_medium_expert")
            .unwrap_err()
            .to_string();
        assert!(err.contains("closest: cheetah_run_medium_expert"), "{err}");
    }
}
