//! D4RL's gym MuJoCo v2 files: the URL D4RL's own `infos.py` gives for each
//! (`http://rail.eecs.berkeley.edu/datasets/offline_rl/gym_mujoco_v2/<file>`, the base
//! overridable by `$VBPR_D4RL_URL` for mirrors and tests), written under the file name D4RL uses
//! into `--data-dir`, else `$D4RL_DATASET_DIR`, else `~/.d4rl/datasets`. The host lists no
//! checksums; the size is the one it sends.

use super::{Plan, RemoteFile};
use crate::data::catalogue::{closest, d4rl_dataset_dir, d4rl_file_name, d4rl_names};
use anyhow::{bail, Result};
use std::path::Path;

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
    let file = d4rl_file_name(name);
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::data::catalogue::D4RL_BASE_URL;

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
