//! Minari datasets from Minari's remote, fetched the way `minari download` does it (minari's
//! `storage/remotes/huggingface.py`): the remote is `$MINARI_REMOTE` (default
//! `hf://farama-minari`: a hub organisation), a dataset id `mujoco/halfcheetah/expert-v0` is
//! the folder `halfcheetah/expert-v0/` of the hub dataset repo `farama-minari/mujoco` (its first
//! component names the repo), and its files land under `<root>/mujoco/` with their paths in the
//! repo (`<root>/mujoco/halfcheetah/expert-v0/data/main_data.hdf5`, `…/data/metadata.json`),
//! the root being `--data-dir`, else `$MINARI_DATASETS_PATH`, else `~/.minari/datasets`. The
//! datasets a remote holds are listed in each repo's `namespace_metadata.json` (`datasets`).

use super::hub::Hub;
use super::NotFound;
use super::{Plan, RemoteFile};
use crate::data::catalogue::{
    check_minari_id, closest, minari_remote_org as remote_org, minari_root,
};
use anyhow::{bail, Result};
use std::path::Path;

/// The files of Minari dataset `id` on `hub`, to where Minari keeps it.
pub fn plan(id: &str, data_dir: Option<&Path>, hub: &Hub) -> Result<Plan> {
    check_minari_id(id)?;
    let org = remote_org()?;
    let (namespace, path) = id.split_once('/').unwrap_or((id, ""));
    let repo = format!("{org}/{namespace}");
    let listed = match hub.list_files(&repo, path, true) {
        Ok(files) => files,
        Err(e) if e.is::<NotFound>() => {
            let near = list(hub)
                .ok()
                .filter(|ids| !ids.is_empty())
                .map(|ids| {
                    format!(
                        "; closest on the remote: {}",
                        closest(id, &ids, 3).join(", ")
                    )
                })
                .unwrap_or_default();
            bail!("Minari dataset '{id}': {e}{near} (`vbpr download --list minari`)")
        }
        Err(e) => return Err(e),
    };
    if !listed
        .iter()
        .any(|f| f.path.ends_with("/data/main_data.hdf5"))
    {
        bail!("Minari dataset '{id}': {repo}'s folder {path} has no data/main_data.hdf5");
    }
    let root = match data_dir {
        Some(d) => d.to_path_buf(),
        None => minari_root(),
    };
    let mut files: Vec<RemoteFile> = listed
        .iter()
        .map(|f| hub.remote_file(&repo, f, &root.join(namespace).join(&f.path)))
        .collect();
    // The namespace's own metadata beside its datasets, as `minari download` keeps it: Minari
    // lists a local namespace only where that file is.
    files.push(RemoteFile {
        url: hub.resolve_url(&repo, &listed[0].revision, "namespace_metadata.json"),
        dest: root.join(namespace).join("namespace_metadata.json"),
        size: None,
        checksum: None,
        token: hub.token.clone(),
        host: super::Host::Hub,
    });
    let next = match data_dir {
        Some(d) => format!(
            "vbpr inspect --obs state --dataset {id} --data-dir {}",
            d.display()
        ),
        None => format!("vbpr inspect --obs state --dataset {id}"),
    };
    Ok(Plan {
        files,
        dataset_dir: root.join(id),
        next,
        warning: None,
    })
}

/// The dataset ids the remote lists: each of its dataset repos' `namespace_metadata.json`
/// `datasets` (a repo without one is no Minari namespace).
pub fn list(hub: &Hub) -> Result<Vec<String>> {
    let org = remote_org()?;
    let mut ids = Vec::new();
    for repo in hub.list_dataset_repos(&org)? {
        let Some(meta) = hub.read_json(&repo, "namespace_metadata.json")? else {
            continue;
        };
        if let Some(datasets) = meta.get("datasets").and_then(|d| d.as_array()) {
            ids.extend(
                datasets
                    .iter()
                    .filter_map(|d| d.as_str())
                    .map(str::to_string),
            );
        }
    }
    ids.sort();
    ids.dedup();
    Ok(ids)
}
