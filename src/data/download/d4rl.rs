//! D4RL's gym MuJoCo v2 files: the URL D4RL's own `infos.py` gives for each
//! (`http://rail.eecs.berkeley.edu/datasets/offline_rl/gym_mujoco_v2/<file>`, the base
//! overridable by `$VBPR_D4RL_URL` for mirrors and tests), written under the file name D4RL uses
//! into `--data-dir`, else `$D4RL_DATASET_DIR`, else `~/.d4rl/datasets`. The host lists no
//! checksums; the size is the one it sends.

use super::{closest, Plan, RemoteFile};
use anyhow::{bail, Result};
use std::path::{Path, PathBuf};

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

/// The file of D4RL dataset `name` on the host at `base`, or a one-line error naming the
/// closest names.
pub fn plan(name: &str, data_dir: Option<&Path>, base: &str) -> Result<Plan> {
    let names = d4rl_names();
    if !names.iter().any(|n| n == name) {
        bail!(
            "no D4RL dataset named '{name}'; closest: {} (`vbpr download --list d4rl`)",
            closest(name, &names, 3).join(", ")
        );
    }
    let file = crate::data::state::d4rl_file_name(name);
    let dir = match data_dir {
        Some(d) => d.to_path_buf(),
        None => d4rl_dataset_dir(),
    };
    let next = match data_dir {
        Some(d) => format!(
            "vbpr inspect --obs state --dataset {name} --data-dir {}",
            d.display()
        ),
        None => format!("vbpr inspect --obs state --dataset {name}"),
    };
    Ok(Plan {
        files: vec![RemoteFile {
            url: format!("{}/{file}", base.trim_end_matches('/')),
            dest: dir.join(&file),
            size: None,
            checksum: None,
            token: None,
            host: super::Host::D4rl,
        }],
        dataset_dir: dir,
        next,
        warning: None,
    })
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn d4rl_names_map_to_d4rl_urls_and_near_misses_name_the_closest() {
        let plan = plan(
            "halfcheetah-medium-expert-v2",
            Some(Path::new("/data")),
            D4RL_BASE_URL,
        )
        .unwrap();
        assert_eq!(
            plan.files[0].url,
            "http://rail.eecs.berkeley.edu/datasets/offline_rl/gym_mujoco_v2/halfcheetah_medium_expert-v2.hdf5"
        );
        assert_eq!(
            plan.files[0].dest,
            Path::new("/data/halfcheetah_medium_expert-v2.hdf5")
        );
        let err = super::plan("halfcheetah-medium-expret-v2", None, D4RL_BASE_URL)
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("closest: halfcheetah-medium-expert-v2"),
            "{err}"
        );
        assert_eq!(d4rl_names().len(), 24);
    }
}
