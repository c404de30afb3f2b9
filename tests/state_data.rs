//! State datasets (the paper's D4RL half) against files written by h5py
//! (tests/golden/make_fixtures.py, `state`): D4RL's `qlearning_dataset` transitions (a timeout row
//! dropped, a terminal kept with done = 1, the 1000-step cut without timeouts), Minari episodes,
//! names resolved where D4RL's and Minari's tools keep them, normalised scores, and bad files
//! as one-line errors through the binary.

mod common;

use common::*;
use serde_json::Value;
use vbpr::data::catalogue::d4rl_file_name;
use vbpr::data::state::{
    d4rl_reference, load_state_dataset, normalized_score, StateDataset, StateFormat,
};

fn state() -> &'static Value {
    &fixtures().manifest["state"]
}

fn assert_rows(got: &[f32], want: &Value, what: &str) {
    let want = f32s(want);
    assert_eq!(got.len(), want.len(), "{what}: length");
    for (i, (g, w)) in got.iter().zip(&want).enumerate() {
        assert!(g.to_bits() == w.to_bits(), "{what}[{i}]: {g} vs {w}");
    }
}

fn assert_transitions(ds: &StateDataset, want: &Value) {
    assert_rows(&ds.observations, &want["observations"], "observations");
    assert_rows(&ds.actions, &want["actions"], "actions");
    assert_rows(&ds.rewards, &want["rewards"], "rewards");
    assert_rows(&ds.next_observations, &want["next_observations"], "next");
    assert_rows(&ds.dones, &want["terminals"], "dones");
}

#[test]
fn d4rl_files_give_qlearning_dataset_transitions() {
    let s = state();
    let d4rl = &s["d4rl"];
    let ds = StateDataset::load(std::path::Path::new(d4rl["path"].as_str().unwrap())).unwrap();
    assert_eq!(ds.format, StateFormat::D4rl);
    assert_eq!((ds.obs_dim, ds.action_dim), (3, 2));
    // 25 rows: 24 candidate transitions, the timeout row dropped, the terminal kept.
    assert_eq!(ds.len(), 23);
    assert_transitions(&ds, &d4rl["expected"]);
    assert_eq!(ds.dones.iter().filter(|&&d| d == 1.0).count(), 1);
    let returns: Vec<f64> = d4rl["episode_returns"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_f64().unwrap())
        .collect();
    assert_eq!(ds.episode_returns.len(), 3);
    for (g, w) in ds.episode_returns.iter().zip(&returns) {
        assert!((g - w).abs() < 1e-9, "{g} vs {w}");
    }
    assert_eq!(ds.env, "halfcheetah");
    assert_eq!(ds.reference, Some((-280.178953, 12135.0)));
    // Without timeouts the episode is cut at its 1000th step (counted as d4rl counts).
    let no = &s["d4rl_no_timeouts"];
    let ds = StateDataset::load(std::path::Path::new(no["path"].as_str().unwrap())).unwrap();
    assert_eq!(ds.len() as u64, no["transitions"].as_u64().unwrap());
    assert_eq!(no["dropped"], serde_json::json!([1002]));
    assert_rows(&ds.next_observations[..2], &no["first_next"], "first next");
    // Transition by transition, as qlearning_dataset gives them (the file's
    // next_observations differ from the next rows, so reading them would fail here).
    assert_transitions(&ds, &no["expected"]);
}

#[test]
fn minari_datasets_give_every_step_with_terminations_as_done() {
    let s = state();
    let m = &s["minari"];
    let root = std::path::Path::new(m["root"].as_str().unwrap());
    let ds = StateDataset::load(&root.join(m["id"].as_str().unwrap())).unwrap();
    assert_eq!(ds.format, StateFormat::Minari);
    // 11 episodes (episode_10 after episode_9, not after episode_1), chunked growable arrays,
    // infos groups: every step, in episode order.
    assert_eq!(ds.len() as u64, m["transitions"].as_u64().unwrap());
    assert_eq!(m["episodes"], 11);
    assert_transitions(&ds, &m["expected"]);
    assert_eq!(ds.env, "HalfCheetah-v5");
    // The dataset's own reference scores win over D4RL's.
    assert_eq!(ds.reference, Some((-100.0, 900.0)));
    let returns: Vec<f64> = f32s(&m["episode_returns"])
        .iter()
        .map(|&r| r as f64)
        .collect();
    assert_eq!(ds.episode_returns.len(), returns.len());
    for (g, w) in ds.episode_returns.iter().zip(&returns) {
        assert!((g - w).abs() < 1e-5 * w.abs().max(1.0), "{g} vs {w}");
    }
}

#[test]
fn names_resolve_under_the_data_root_and_the_tools_own_folders() {
    assert_eq!(
        d4rl_file_name("halfcheetah-medium-expert-v2"),
        "halfcheetah_medium_expert-v2.hdf5"
    );
    assert_eq!(d4rl_file_name("hopper-medium-v2"), "hopper_medium-v2.hdf5");
    let s = state();
    let d4rl_root = std::path::Path::new(s["d4rl_root"].as_str().unwrap());
    // Under --data-dir.
    let ds = load_state_dataset("halfcheetah-medium-expert-v2", Some(d4rl_root)).unwrap();
    assert_eq!(ds.len(), 23);
    // Under $D4RL_DATASET_DIR / $MINARI_DATASETS_PATH, through the binary.
    let empty = temp_dir("state-names");
    let run = |args: &[&str]| {
        vbpr()
            .args(["inspect", "--obs", "state", "--data-dir"])
            .arg(&*empty)
            .args(args)
            .env("D4RL_DATASET_DIR", d4rl_root)
            .env(
                "MINARI_DATASETS_PATH",
                s["minari"]["root"].as_str().unwrap(),
            )
            .output()
            .unwrap()
    };
    let out = run(&["--dataset", "halfcheetah-medium-expert-v2"]);
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(
        text.contains("23 transitions (1 terminal), 3 episodes, state dim 3, action dim 2"),
        "{text}"
    );
    let out = run(&["--dataset", "mujoco/halfcheetah/expert-v0"]);
    let text = String::from_utf8_lossy(&out.stdout);
    let minari = format!(
        "Minari, env HalfCheetah-v5, {} transitions",
        s["minari"]["transitions"]
    );
    assert!(text.contains(&minari), "{text}");
    // The name says it is state: no --obs needed, and --obs pixels contradicts it.
    let bare = |args: &[&str]| {
        vbpr()
            .arg("inspect")
            .args(args)
            .env("D4RL_DATASET_DIR", d4rl_root)
            .env(
                "MINARI_DATASETS_PATH",
                s["minari"]["root"].as_str().unwrap(),
            )
            .output()
            .unwrap()
    };
    let out = bare(&["--dataset", "halfcheetah-medium-expert-v2"]);
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(text.contains("23 transitions (1 terminal)"), "{text}");
    let out = bare(&["--dataset", "mujoco/halfcheetah/expert-v0"]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let out = bare(&[
        "--dataset",
        "halfcheetah-medium-expert-v2",
        "--obs",
        "pixels",
    ]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{err}");
    assert!(
        err.contains("holds state") && err.contains("--obs pixels"),
        "{err}"
    );
    // A name that is neither lists both kinds of names.
    let out = bare(&["--dataset", "cheetah_sprint_medium"]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{err}");
    assert!(
        err.contains("cheetah_run")
            && err.contains("halfcheetah-medium-expert-v2")
            && err.contains("mujoco/halfcheetah/expert-v0"),
        "{err}"
    );
    // Missing: one line naming where it looked.
    let out = run(&["--dataset", "walker2d-expert-v2"]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{err}");
    assert_eq!(err.lines().count(), 1, "{err}");
    assert!(
        err.contains("walker2d_expert-v2.hdf5") && err.contains("not found"),
        "{err}"
    );
}

#[test]
fn bad_state_files_are_one_line_errors_naming_the_file() {
    for case in state()["bad"].as_array().unwrap() {
        let path = case["path"].as_str().unwrap();
        let out = vbpr()
            .args(["inspect", "--obs", "state", "--dataset", path])
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(1), "{case}: {err}");
        assert_eq!(err.lines().count(), 1, "{case}: {err}");
        assert!(
            err.contains(path) && err.contains(case["expect"].as_str().unwrap()),
            "{case}: {err}"
        );
    }
}

#[test]
fn normalised_scores_use_d4rls_reference_returns() {
    let hc = d4rl_reference("HalfCheetah-v5").unwrap();
    assert_eq!(hc, (-280.178953, 12135.0));
    assert!((normalized_score(12135.0, hc) - 100.0).abs() < 1e-12);
    assert!(normalized_score(-280.178953, hc).abs() < 1e-12);
    assert_eq!(
        d4rl_reference("mujoco/walker2d/medium-v0"),
        Some((1.629008, 4592.3))
    );
    assert_eq!(
        d4rl_reference("hopper-medium-v2"),
        Some((-20.272305, 3234.3))
    );
    assert_eq!(d4rl_reference("cheetah_run"), None);
}

/// `vbpr inspect --obs state --max-memory` is honoured for D4RL files and Minari datasets: a
/// limit below what the transitions take stops before reading, in one line naming the file, the
/// size needed and the limit; a limit above it loads.
#[test]
fn a_state_dataset_larger_than_the_memory_limit_stops_before_loading() {
    let s = state();
    let minari = std::path::Path::new(s["minari"]["root"].as_str().unwrap())
        .join(s["minari"]["id"].as_str().unwrap());
    for (path, file) in [
        (
            std::path::PathBuf::from(s["d4rl"]["path"].as_str().unwrap()),
            s["d4rl"]["path"].as_str().unwrap().to_string(),
        ),
        (minari.clone(), "main_data.hdf5".to_string()),
    ] {
        let inspect = |limit: &str| {
            vbpr()
                .args([
                    "inspect",
                    "--obs",
                    "state",
                    "--max-memory",
                    limit,
                    "--dataset",
                ])
                .arg(&path)
                .output()
                .unwrap()
        };
        let out = inspect("100");
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(1), "{err}");
        assert_eq!(err.lines().count(), 1, "{err}");
        assert!(
            err.contains(&file)
                && err.contains("loading needs about")
                && err.contains("--max-memory"),
            "{err}"
        );
        let out = inspect("1G");
        assert!(
            out.status.success(),
            "{}",
            String::from_utf8_lossy(&out.stderr)
        );
    }
}

/// Minari out: `vbpr convert --to minari` of a D4RL file vbpr wrote gives a dataset the real
/// `minari` package (0.5.4, in the test venv) loads with the file's episodes — count, steps,
/// per-episode returns, terminations and the T+1 observations — and vbpr reads it back with
/// every step and the same returns.
#[test]
fn a_converted_minari_dataset_loads_in_minari_with_the_same_episodes() {
    let dir = temp_dir("minari-out");
    let file = dir.join("halfcheetah_medium-v5.hdf5");
    let rows = write_state_dataset(&file, 20);
    let root = dir.join("minari");
    let out = vbpr()
        .args(["convert", "--to", "minari"])
        .arg(&file)
        .arg("--out")
        .arg(&root)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let id = "vbpr/halfcheetah/medium-v5";
    assert!(root.join(id).join("data/metadata.json").is_file());
    assert!(root.join("vbpr/namespace_metadata.json").is_file());
    let script = r#"
import json, sys, os
import minari
ds = minari.load_dataset(sys.argv[1])
eps = list(ds.iterate_episodes())
print(json.dumps(dict(
    total_episodes=ds.total_episodes, total_steps=ds.total_steps,
    returns=[float(e.rewards.sum()) for e in eps],
    lengths=[int(len(e.rewards)) for e in eps],
    obs_rows=[int(e.observations.shape[0]) for e in eps],
    terminations=[int(e.terminations.sum()) for e in eps],
    episodes=[dict(observations=[float(x) for x in e.observations.reshape(-1)],
                   actions=[float(x) for x in e.actions.reshape(-1)],
                   rewards=[float(x) for x in e.rewards],
                   terminations=[bool(x) for x in e.terminations],
                   truncations=[bool(x) for x in e.truncations]) for e in eps],
    env_id=ds.spec.env_spec.id if ds.spec.env_spec else None,
    obs_space=[list(ds.spec.observation_space.shape), str(float(ds.spec.observation_space.low.min())),
               str(float(ds.spec.observation_space.high.max()))],
    act_space=[list(ds.spec.action_space.shape), str(float(ds.spec.action_space.low.min())),
               str(float(ds.spec.action_space.high.max()))],
    normalized=[float(x) for x in minari.get_normalized_score(ds, __import__("numpy").array([0.0, 1000.0]))])))
"#;
    let out = std::process::Command::new(python())
        .args(["-c", script, id])
        .env("MINARI_DATASETS_PATH", &root)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let got: Value = serde_json::from_slice(&out.stdout).unwrap();
    let returns = rows.episode_returns();
    assert_eq!(got["total_episodes"], 3);
    assert_eq!(got["total_steps"].as_u64(), Some(rows.len() as u64));
    assert_eq!(got["lengths"], serde_json::json!([20, 8, 20]));
    assert_eq!(got["obs_rows"], serde_json::json!([21, 9, 21]));
    assert_eq!(got["terminations"], serde_json::json!([0, 1, 0]));
    assert_eq!(got["env_id"], "HalfCheetah-v5");
    // The spaces as Minari deserialises them (HalfCheetah's 17 unbounded states, 6 actions in
    // [-1, 1]) and the reference returns Minari normalises with: D4RL's.
    assert_eq!(got["obs_space"], serde_json::json!([[17], "-inf", "inf"]));
    assert_eq!(got["act_space"], serde_json::json!([[6], "-1.0", "1.0"]));
    let reference = vbpr::data::state::d4rl_reference("HalfCheetah-v5").unwrap();
    for (g, ret) in got["normalized"]
        .as_array()
        .unwrap()
        .iter()
        .zip([0.0, 1000.0])
    {
        let want = vbpr::data::state::normalized_score(ret, reference) / 100.0;
        assert!((g.as_f64().unwrap() - want).abs() < 1e-6, "{g} vs {want}");
    }
    for (g, w) in got["returns"].as_array().unwrap().iter().zip(&returns) {
        assert!((g.as_f64().unwrap() - w).abs() < 1e-4, "{g} vs {w}");
    }
    // Every episode as Minari reads it, row for row: its T observations and the T+1st (the
    // last transition's next observation), actions, rewards, and the ending's kind on the last
    // step only (episode 1 terminated, 0 and 2 cut by the time limit).
    let (o, a) = (17, 6);
    let mut start = 0;
    for (e, (len, ep)) in [20usize, 8, 20]
        .into_iter()
        .zip(got["episodes"].as_array().unwrap())
        .enumerate()
    {
        let end = start + len;
        let mut obs = rows.observations[start * o..end * o].to_vec();
        obs.extend_from_slice(&rows.next_observations[(end - 1) * o..end * o]);
        assert_rows(
            &obs,
            &ep["observations"],
            &format!("episode {e} observations"),
        );
        let acts = &rows.actions[start * a..end * a];
        assert_rows(acts, &ep["actions"], &format!("episode {e} actions"));
        let rewards = &rows.rewards[start..end];
        assert_rows(rewards, &ep["rewards"], &format!("episode {e} rewards"));
        let flags = |v: &[u8]| serde_json::json!(v.iter().map(|&x| x != 0).collect::<Vec<_>>());
        assert_eq!(
            ep["terminations"],
            flags(&rows.terminals[start..end]),
            "episode {e}"
        );
        let truncated: Vec<u8> = (start..end)
            .map(|i| rows.timeouts[i] & (1 - rows.terminals[i]))
            .collect();
        assert_eq!(ep["truncations"], flags(&truncated), "episode {e}");
        assert_eq!(
            ep["truncations"].as_array().unwrap().last().unwrap(),
            &serde_json::json!(e != 1),
            "episode {e}"
        );
        start = end;
    }
    // vbpr reads its own output: every step, the same rows and returns.
    let ds = StateDataset::load(&root.join(id)).unwrap();
    assert_eq!(ds.format, StateFormat::Minari);
    assert_eq!(ds.len(), rows.len());
    let same = |got: &[f32], want: &[f32], what: &str| {
        assert!(
            got.len() == want.len()
                && got
                    .iter()
                    .zip(want)
                    .all(|(g, w)| g.to_bits() == w.to_bits()),
            "{what} read back"
        );
    };
    same(&ds.observations, &rows.observations, "observations");
    same(&ds.actions, &rows.actions, "actions");
    same(
        &ds.next_observations,
        &rows.next_observations,
        "next observations",
    );
    for (g, w) in ds.episode_returns.iter().zip(&returns) {
        assert!((g - w).abs() < 1e-4, "{g} vs {w}");
    }
}
