//! V-D4RL from the Hugging Face dataset repo `conglu/vd4rl` (the mirror torchrl's V-D4RL loader
//! reads). The repo keeps V-D4RL's data root under `vd4rl/`: a dataset name's folder
//! (`main/cheetah_run/medium_expert/84px`, the layout `vbpr` reads) is
//! `vd4rl/main/cheetah_run/medium_expert/84px` there, and its shards are written to the same
//! folder under the data root (`--data-dir`, else `$VBPR_DATA_DIR`, else `./vd4rl_data`).

use super::hub::Hub;
use super::NotFound;
use super::Plan;
use crate::data::catalogue::{closest, VD4RL_REPO, VD4RL_REPO_ROOT as REPO_ROOT};
use crate::data::names::{self, ShardFormat};
use anyhow::{bail, Result};
use std::path::Path;

/// The shards of V-D4RL dataset `name` on `hub`, to their folder under the data root.
pub fn plan(name: &str, data_dir: Option<&Path>, hub: &Hub) -> Result<Plan> {
    let (rel, format, _) = names::name_to_relative(name)?;
    let rel = rel.to_string_lossy().replace('\\', "/");
    let folder = format!("{REPO_ROOT}/{rel}");
    let listed = match hub.list_files(VD4RL_REPO, &folder, false) {
        Ok(files) => files,
        Err(e) if e.is::<NotFound>() => {
            let near = list(hub)
                .map(|on_hub| {
                    format!(
                        "; closest on the hub: {}",
                        closest(name, &on_hub, 3).join(", ")
                    )
                })
                .unwrap_or_default();
            bail!("V-D4RL dataset '{name}': {e}{near} (`vbpr download --list v-d4rl`)")
        }
        Err(e) => return Err(e),
    };
    let root = names::data_root(data_dir);
    let dir = root.join(&rel);
    let files: Vec<_> = listed
        .iter()
        .filter(|f| {
            let ext = f.path.rsplit('.').next().unwrap_or("");
            format.extensions().contains(&ext)
        })
        .map(|f| {
            let file_name = f.path.rsplit('/').next().unwrap_or(&f.path);
            hub.remote_file(VD4RL_REPO, f, &dir.join(file_name))
        })
        .collect();
    if files.is_empty() {
        bail!(
            "V-D4RL dataset '{name}': the hub's folder {folder} in {VD4RL_REPO} holds no *.{} files",
            format.extensions().join(", *.")
        );
    }
    let next = match data_dir {
        Some(d) => format!("vbpr inspect --dataset {name} --data-dir {}", d.display()),
        None => format!("vbpr inspect --dataset {name}"),
    };
    Ok(Plan {
        files,
        dataset_dir: dir,
        next,
        warning: (format == ShardFormat::Npz).then(|| {
            "the hub's 64px folders hold 100 of the 400 episodes V-D4RL's Google Drive has \
             (V-D4RL issue #17); the 84px names are complete"
                .to_string()
        }),
    })
}

/// The V-D4RL names of the hub's folders that hold shards (its `multitask/` sets have none).
pub fn list(hub: &Hub) -> Result<Vec<String>> {
    let files = hub.list_files(VD4RL_REPO, REPO_ROOT, true)?;
    let mut out: Vec<String> = files
        .iter()
        .filter(|f| f.path.ends_with(".hdf5") || f.path.ends_with(".npz"))
        .filter_map(|f| {
            let folder = f.path.rsplit_once('/')?.0;
            names::relative_to_name(folder.strip_prefix(REPO_ROOT)?)
        })
        .collect();
    out.sort();
    out.dedup();
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_known_name_is_its_folders_name() {
        for name in crate::data::catalogue::vd4rl_known_names() {
            let (rel, _, _) = names::name_to_relative(&name).unwrap();
            let rel = rel.to_string_lossy().to_string();
            assert_eq!(
                names::relative_to_name(&rel).as_deref(),
                Some(name.as_str()),
                "{rel}"
            );
        }
        assert_eq!(
            names::relative_to_name("multitask/cheetah_run_medium_expert/84px"),
            None
        );
        assert_eq!(
            names::relative_to_name("main/cheetah_run/medium/32px"),
            None
        );
    }
}
