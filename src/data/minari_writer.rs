//! Minari out: a state dataset in the layout Minari 0.5 writes and `minari.load_dataset` reads
//! (`vbpr convert --to minari`, `vbpr behaviour d4rl --format minari`).
//!
//! `<root>/<namespace…>/<name>/data/main_data.hdf5`: one group `episode_<i>` per episode with
//! `observations` (T+1, d) — the episode's states and its last next state — `actions` (T, a),
//! `rewards`, `terminations`, `truncations` (T,), an `infos` group, attributes `id` and
//! `total_steps`; beside it `metadata.json` (dataset id, totals, the spaces serialised as Minari
//! serialises them, the Gymnasium env spec where vbpr knows the env, D4RL's reference scores,
//! `minari_version`), and an empty `namespace_metadata.json` in each namespace folder, as Minari
//! leaves them. Episodes end at a terminal or timeout row (or the last row, cut: a truncation).
//! Booleans are written as 0/1 bytes (Minari's own are h5py bools; both read as 0/1).

use super::catalogue::check_minari_id as check_id;
use super::state_writer::D4rlRows;
use anyhow::{bail, Context, Result};
use hdf5_pure::{AttrValue, FileBuilder};
use std::path::{Path, PathBuf};

/// The Minari version whose layout this writes (and whose loader the tests check it with).
pub const MINARI_VERSION: &str = "0.5.4";

/// The Gymnasium env spec Minari stores (gymnasium's `EnvSpec.to_json`), for the envs vbpr hosts.
fn env_spec(env: &str) -> Option<serde_json::Value> {
    let (entry, threshold) = match env {
        "HalfCheetah-v5" => (
            "gymnasium.envs.mujoco.half_cheetah_v5:HalfCheetahEnv",
            Some(4800.0),
        ),
        "Hopper-v5" => ("gymnasium.envs.mujoco.hopper_v5:HopperEnv", Some(3800.0)),
        "Walker2d-v5" => ("gymnasium.envs.mujoco.walker2d_v5:Walker2dEnv", None),
        _ => return None,
    };
    Some(serde_json::json!({
        "id": env, "entry_point": entry, "reward_threshold": threshold,
        "nondeterministic": false, "max_episode_steps": 1000, "order_enforce": true,
        "disable_env_checker": false, "kwargs": {}, "additional_wrappers": [],
        "vector_entry_point": null
    }))
}

/// A Box space as Minari serialises it (`serialize_space`).
fn box_space(dtype: &str, dim: usize, low: f64, high: f64) -> String {
    let bound = |v: f64| {
        if v.is_infinite() {
            serde_json::Value::String(if v > 0.0 { "inf" } else { "-inf" }.into())
        } else {
            serde_json::json!(v)
        }
    };
    let low: Vec<_> = (0..dim).map(|_| bound(low)).collect();
    let high: Vec<_> = (0..dim).map(|_| bound(high)).collect();
    // Minari writes ±Infinity (Python's json); serde_json cannot, so the bounds go in as
    // strings and are turned into the bare words Python's json.loads reads.
    serde_json::json!({"type": "Box", "dtype": dtype, "shape": [dim], "low": low, "high": high})
        .to_string()
        .replace("\"-inf\"", "-Infinity")
        .replace("\"inf\"", "Infinity")
}

/// What Minari's metadata needs beyond the episodes.
pub struct MinariInfo<'a> {
    pub dataset_id: &'a str,
    /// The Gymnasium env the data came from (`HalfCheetah-v5`), if known.
    pub env: Option<&'a str>,
    pub reference: Option<(f64, f64)>,
    pub description: String,
}

/// Write `rows` as the Minari dataset `info.dataset_id` under `root`; returns its folder.
pub fn write_minari(root: &Path, rows: &D4rlRows, info: &MinariInfo) -> Result<PathBuf> {
    check_id(info.dataset_id)?;
    if rows.is_empty() {
        bail!("{}: no transitions to write", info.dataset_id);
    }
    let (d, a) = (rows.obs_dim, rows.action_dim);
    let mut fb = FileBuilder::new();
    let (mut start, mut episode, mut steps) = (0usize, 0i64, 0usize);
    for i in 0..rows.len() {
        let last = i + 1 == rows.len();
        if !(rows.terminals[i] != 0 || rows.timeouts[i] != 0 || last) {
            continue;
        }
        let t = i + 1 - start;
        let mut obs = rows.observations[start * d..(i + 1) * d].to_vec();
        obs.extend_from_slice(&rows.next_observations[i * d..(i + 1) * d]);
        let obs: Vec<f64> = obs.iter().map(|&x| x as f64).collect();
        let rewards: Vec<f64> = rows.rewards[start..=i].iter().map(|&r| r as f64).collect();
        let terminations = rows.terminals[start..=i].to_vec();
        let mut truncations = rows.timeouts[start..=i].to_vec();
        if last && rows.terminals[i] == 0 {
            truncations[t - 1] = 1;
        }
        let mut g = fb.create_group(&format!("episode_{episode}"));
        g.create_dataset("observations")
            .with_f64_data(&obs)
            .with_shape(&[t as u64 + 1, d as u64]);
        g.create_dataset("actions")
            .with_f32_data(&rows.actions[start * a..(i + 1) * a])
            .with_shape(&[t as u64, a as u64]);
        g.create_dataset("rewards")
            .with_f64_data(&rewards)
            .with_shape(&[t as u64]);
        g.create_dataset("terminations")
            .with_u8_data(&terminations)
            .with_shape(&[t as u64]);
        g.create_dataset("truncations")
            .with_u8_data(&truncations)
            .with_shape(&[t as u64]);
        let infos = g.create_group("infos");
        g.add_group(infos.finish());
        g.set_attr("id", AttrValue::I64(episode));
        g.set_attr("total_steps", AttrValue::I64(t as i64));
        fb.add_group(g.finish());
        episode += 1;
        steps += t;
        start = i + 1;
    }
    let dir = root.join(info.dataset_id);
    let data = dir.join("data");
    std::fs::create_dir_all(&data).with_context(|| format!("{}: cannot create", data.display()))?;
    let file = data.join("main_data.hdf5");
    let tmp = data.join("main_data.hdf5.partial");
    fb.write(&tmp)
        .map_err(|e| anyhow::anyhow!("{}: cannot write ({e})", tmp.display()))?;
    std::fs::rename(&tmp, &file)
        .with_context(|| format!("{}: cannot move into place", file.display()))?;
    let bytes = std::fs::metadata(&file).map_or(0, |m| m.len());
    let mut meta = serde_json::json!({
        "dataset_id": info.dataset_id,
        "total_episodes": episode,
        "total_steps": steps,
        "data_format": "hdf5",
        "observation_space": "OBS",
        "action_space": "ACT",
        "algorithm_name": "vbpr",
        "author": ["vbpr"],
        "author_email": ["none"],
        "code_permalink": "none",
        "description": info.description,
        "minari_version": MINARI_VERSION,
        "dataset_size": (bytes as f64 / 1e6 * 1000.0).round() / 1000.0,
        "vbpr_version": crate::version(),
    });
    if let Some(spec) = info.env.and_then(env_spec) {
        meta["env_spec"] = serde_json::Value::String(spec.to_string());
    }
    if let Some((lo, hi)) = info.reference {
        meta["ref_min_score"] = lo.into();
        meta["ref_max_score"] = hi.into();
    }
    // The spaces as JSON strings inside the JSON, with Python's bare Infinity.
    let text = serde_json::to_string(&meta)?
        .replace(
            "\"OBS\"",
            &serde_json::to_string(&box_space("float64", d, f64::NEG_INFINITY, f64::INFINITY))?,
        )
        .replace(
            "\"ACT\"",
            &serde_json::to_string(&box_space("float32", a, -1.0, 1.0))?,
        );
    crate::metrics::write_atomic(&data.join("metadata.json"), text.as_bytes())?;
    // Minari leaves an empty namespace_metadata.json in every namespace folder.
    let mut ns = dir.parent();
    while let Some(folder) = ns.filter(|f| f.starts_with(root) && *f != root) {
        let path = folder.join("namespace_metadata.json");
        if !path.exists() {
            crate::metrics::write_atomic(&path, b"{}")?;
        }
        ns = folder.parent();
    }
    Ok(dir)
}
