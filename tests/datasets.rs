//! The data layer against fixtures written by h5py and numpy.

mod common;

use common::*;
use std::path::{Path, PathBuf};
use vbpr::data::names::{name_to_relative, ShardFormat};
use vbpr::data::shard::ShardRows;
use vbpr::data::{hdf5_shard, npz_episode, resolve_dataset, FrameStore, StoreOptions};

#[test]
fn names_resolve_to_vd4rl_layout() {
    let cases = [
        (
            "cheetah_run_medium_expert",
            "main/cheetah_run/medium_expert/84px",
            ShardFormat::Hdf5,
            "cheetah_run",
        ),
        (
            "walker_walk_medium_replay",
            "main/walker_walk/medium_replay/84px",
            ShardFormat::Hdf5,
            "walker_walk",
        ),
        (
            "humanoid_walk_random_64px",
            "main/humanoid_walk/random/64px",
            ShardFormat::Npz,
            "humanoid_walk",
        ),
        (
            "distracting_cheetah_medium_expert_hard",
            "distracting/cheetah_medium_expert/84px/hard",
            ShardFormat::Hdf5,
            "cheetah_run",
        ),
        (
            "distracting_walker_walk_random_easy_64px",
            "distracting/walker_walk_random/64px/easy",
            ShardFormat::Npz,
            "walker_walk",
        ),
    ];
    for (name, rel, format, task) in cases {
        let (r, f, t) = name_to_relative(name).unwrap();
        assert_eq!(r, PathBuf::from(rel), "{name}");
        assert_eq!(f, format, "{name}");
        assert_eq!(t, task, "{name}");
    }
    for bad in [
        "cheetah_fly_medium",
        "cheetah_run_superb",
        "distracting_cheetah_medium_expert_extreme",
    ] {
        assert!(name_to_relative(bad).is_err(), "{bad} should not resolve");
    }
}

#[test]
fn resolution_uses_flag_then_env_then_default() {
    let fx = fixtures();
    let spec = resolve_dataset("cheetah_run_medium", Some(&fx.data_dir())).unwrap();
    assert_eq!(spec.files.len(), 2);
    assert!(spec.files.windows(2).all(|w| w[0] < w[1]), "shards sorted");
    assert_eq!(spec.task.as_deref(), Some("cheetah_run"));
    // A direct path works too, with the format detected from the files.
    let direct = resolve_dataset(fx.dataset("npz")["dir"].as_str().unwrap(), None).unwrap();
    assert_eq!(direct.format, ShardFormat::Npz);
    assert_eq!(direct.task.as_deref(), Some("walker_walk"));
    // Through the environment variable, in a child process (env is process-global).
    let out = vbpr()
        .args(["inspect", "--dataset", "cheetah_run_medium"])
        .env("VBPR_DATA_DIR", fx.data_dir())
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(stdout.contains("22 transitions"), "{stdout}");
    // Missing directory names where it looked.
    let err =
        resolve_dataset("cheetah_run_expert", Some(Path::new("/nonexistent/vd4rl"))).unwrap_err();
    assert!(
        format!("{err:#}").contains("/nonexistent/vd4rl/main/cheetah_run/expert/84px"),
        "{err:#}"
    );
}

fn check_against_manifest(rows: &ShardRows, frames: &[u8], expected: &serde_json::Value) {
    let n = expected["rows"].as_u64().unwrap() as usize;
    assert_eq!(rows.rows, n);
    let episodes: Vec<(usize, usize)> = expected["episodes"]
        .as_array()
        .unwrap()
        .iter()
        .map(|e| {
            (
                e[0].as_u64().unwrap() as usize,
                e[1].as_u64().unwrap() as usize,
            )
        })
        .collect();
    assert_eq!(rows.segments.episodes, episodes);
    assert_eq!(rows.segments.leading_rows, 0);
    assert_eq!(rows.segments.open_tail, None);
    assert_eq!(rows.actions, f32s(&expected["action"]));
    assert_eq!(rows.rewards, f32s(&expected["reward"]));
    let fb = rows.frame_bytes();
    for r in 0..n {
        let frame = &frames[r * fb..][..fb];
        let sum: i64 = frame.iter().map(|&b| b as i64).sum();
        let wsum: i64 = frame
            .iter()
            .enumerate()
            .map(|(i, &b)| b as i64 * ((i % 251) as i64 + 1))
            .sum();
        assert_eq!(
            sum,
            expected["frame_sum"][r].as_i64().unwrap(),
            "row {r} sum"
        );
        assert_eq!(
            wsum,
            expected["frame_wsum"][r].as_i64().unwrap(),
            "row {r} weighted sum"
        );
    }
}

#[test]
fn readers_return_what_h5py_and_numpy_wrote() {
    let fx = fixtures();
    let shards = fx.manifest["shards"].as_object().unwrap();
    assert_eq!(shards.len(), 4);
    for (path, expected) in shards {
        let path = Path::new(path);
        let npz = path.extension().unwrap() == "npz";
        let rows = if npz {
            npz_episode::inspect(path)
        } else {
            hdf5_shard::inspect(path)
        }
        .unwrap();
        let mut frames = vec![0u8; rows.rows * rows.frame_bytes()];
        if npz {
            npz_episode::read_frames(&rows, &mut frames).unwrap();
            assert_eq!(rows.frame_shape, [3, 64, 64]);
        } else {
            hdf5_shard::read_frames(&rows, &mut frames).unwrap();
            assert_eq!(rows.frame_shape, [3, 84, 84]);
        }
        check_against_manifest(&rows, &frames, expected);
    }
}

#[test]
fn frame_store_loads_both_formats() {
    let fx = fixtures();
    for key in ["hdf5", "npz"] {
        let spec = resolve_dataset(
            fx.dataset(key)["name"].as_str().unwrap(),
            Some(&fx.data_dir()),
        )
        .unwrap();
        let (store, report) =
            FrameStore::load(&spec.files, spec.format, StoreOptions::default()).unwrap();
        assert_eq!(report.rows, store.rows());
        // Memory is the raw frames plus small per-row arrays: no stacked copies.
        assert_eq!(store.frames().len(), store.rows() * store.frame_bytes());
        assert!(report.total_bytes < store.frames().len() + 64 * store.rows());
        if key == "hdf5" {
            assert_eq!(
                store.len() as u64,
                fx.dataset("hdf5")["transitions_nstep3"].as_u64().unwrap()
            );
        } else {
            // Episodes of 10 and 11 rows: 10−3 + 11−3 samples.
            assert_eq!(store.len(), 15);
        }
    }
}

/// A store whose frame at row r is filled with the byte r, so stacks can be read off directly.
fn numbered_store(episode_lens: &[usize], nstep: usize) -> FrameStore {
    let size = 16;
    let fb = 3 * size * size;
    let rows: usize = episode_lens.iter().sum();
    let mut frames = Vec::with_capacity(rows * fb);
    for r in 0..rows {
        frames.extend(std::iter::repeat_n(r as u8, fb));
    }
    let mut episodes = Vec::new();
    let mut start = 0;
    for &l in episode_lens {
        episodes.push((start, l));
        start += l;
    }
    let shard = ShardRows {
        path: PathBuf::from("numbered.hdf5"),
        rows,
        frame_shape: [3, size, size],
        action_dim: 2,
        actions: (0..rows).flat_map(|r| [r as f32, -(r as f32)]).collect(),
        rewards: (0..rows).map(|r| r as f32).collect(),
        discounts: vec![1.0; rows],
        segments: vbpr::data::shard::Segments {
            episodes,
            ..Default::default()
        },
    };
    FrameStore::from_shards(
        vec![shard],
        frames,
        StoreOptions {
            frame_stack: 3,
            nstep,
            gamma: 0.5,
        },
    )
    .unwrap()
}

#[test]
fn frame_stack_nstep_and_boundaries_hand_computed() {
    // Two episodes of 6 rows: rows 0..6 and 6..12; n = 2.
    let store = numbered_store(&[6, 6], 2);
    // Valid sample rows: 1..=4 in each episode (row 0 is the reset row, rows 5 lack a 2-step
    // continuation inside the episode).
    let rows: Vec<usize> = (0..store.len()).map(|k| store.sample_row(k)).collect();
    assert_eq!(rows, vec![1, 2, 3, 4, 7, 8, 9, 10]);
    // Sample at row 1: obs = frames (-2,-1,0) padded with frame 0 → [0,0,0];
    // next obs = frames (0,1,2) → [0,1,2]... for n=2 next ends at row 1+2−1 = 2.
    let (obs, next) = store.sample_frame_rows(0);
    assert_eq!(obs, vec![0, 0, 0]);
    assert_eq!(next, vec![0, 1, 2]);
    // Sample at row 4: obs frames 1,2,3; next obs 3,4,5.
    let (obs, next) = store.sample_frame_rows(3);
    assert_eq!(obs, vec![1, 2, 3]);
    assert_eq!(next, vec![3, 4, 5]);
    // Second episode's first sample (row 7) pads with row 6, never row 5.
    let (obs, next) = store.sample_frame_rows(4);
    assert_eq!(obs, vec![6, 6, 6]);
    assert_eq!(next, vec![6, 7, 8]);
    // n-step reward r[i] + γ r[i+1] with γ = 0.5, discount γ².
    assert_eq!(store.sample_return(3), (4.0 + 0.5 * 5.0, 0.25));
    assert_eq!(store.sample_return(4), (7.0 + 0.5 * 8.0, 0.25));
    // The batch carries the same: bytes of the stacked frames, action[i].
    let batch = store.batch(&[3, 4], None, 4, vbpr::data::Frames::ObsAndNext);
    let plane = 3 * 16 * 16;
    let firsts: Vec<u8> = batch.obs.chunks(plane).map(|c| c[0]).collect();
    assert_eq!(firsts, vec![1, 2, 3, 6, 6, 6]);
    let next_firsts: Vec<u8> = batch.next_obs.chunks(plane).map(|c| c[0]).collect();
    assert_eq!(next_firsts, vec![3, 4, 5, 6, 7, 8]);
    assert_eq!(batch.action, vec![4.0, -4.0, 7.0, -7.0]);
    assert_eq!(batch.rows, vec![4, 7]);
}

#[test]
fn sampling_is_uniform_over_valid_rows() {
    let store = numbered_store(&[6, 6], 2);
    let mut rng = vbpr::rng::rng_for(0, 9, 0);
    let ids = store.sample_ids(&mut rng, 8000);
    let mut counts = vec![0usize; store.len()];
    ids.iter().for_each(|&k| counts[k] += 1);
    // 1000 expected per row; 4 sigma ≈ 120.
    assert!(
        counts.iter().all(|&c| (880..=1120).contains(&c)),
        "{counts:?}"
    );
}

#[test]
fn every_bad_input_is_one_clear_line() {
    let fx = fixtures();
    let cases = fx.manifest["bad"].as_array().unwrap();
    assert!(cases.len() >= 12);
    for case in cases {
        let name = case["case"].as_str().unwrap();
        let dir = case["dir"].as_str().unwrap();
        let expect = case["expect"].as_str().unwrap();
        let out = vbpr()
            .args([
                "pretrain",
                "--dataset",
                dir,
                "--steps",
                "1",
                "--batch-size",
                "2",
                "--device",
                "cpu",
                "--quiet",
                "--out",
            ])
            .arg(fx.root.join("bad-out").join(name))
            .output()
            .unwrap();
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(1), "{name}: {stderr}");
        // One error line (an informational load report may precede it).
        let lines: Vec<&str> = stderr.lines().filter(|l| l.contains("error")).collect();
        assert_eq!(
            lines.len(),
            1,
            "{name}: expected one error line, got {stderr}"
        );
        assert!(lines[0].starts_with("error: "), "{name}: {stderr}");
        assert!(
            lines[0].contains(expect),
            "{name}: '{expect}' not in {stderr}"
        );
        assert!(!stderr.contains("panicked"), "{name}: {stderr}");
        // Every message names a file or directory of the fixture.
        assert!(lines[0].contains(dir), "{name}: {stderr}");
    }
}

#[test]
fn missing_dataset_dir_is_an_error() {
    let out = vbpr()
        .args([
            "pretrain",
            "--dataset",
            "cheetah_run_medium",
            "--data-dir",
            "/nonexistent",
            "--quiet",
        ])
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1));
    assert!(stderr.contains("does not exist"), "{stderr}");
}

#[test]
fn rust_writer_output_reads_back_in_h5py() {
    // vbpr's own writer (used by `collect` and the built-in dataset) must produce files that
    // h5py reads as V-D4RL's layout.
    let dir = temp_dir("writer");
    let spec = vbpr::synthetic::SyntheticSpec {
        shards: 1,
        episodes_per_shard: 2,
        rows_per_episode: 7,
        ..Default::default()
    };
    let files = vbpr::synthetic::write_synthetic_dataset(&dir, &spec).unwrap();
    let script = r#"
import h5py, sys, json
f = h5py.File(sys.argv[1], 'r')
print(json.dumps({k: [list(f[k].shape), str(f[k].dtype)] for k in f.keys()} | {'sum': int(f['observation'][:].astype('int64').sum()), 'st': f['step_type'][:].tolist()}))
"#;
    let out = std::process::Command::new(python())
        .args(["-c", script])
        .arg(&files[0])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(v["observation"][0], serde_json::json!([14, 3, 84, 84]));
    assert_eq!(v["observation"][1], "uint8");
    assert_eq!(v["action"][1], "float32");
    assert_eq!(v["step_type"][1], "int64");
    assert_eq!(
        v["st"],
        serde_json::json!([0, 1, 1, 1, 1, 1, 2, 0, 1, 1, 1, 1, 1, 2])
    );
    let (store, _) = FrameStore::load(&files, ShardFormat::Hdf5, StoreOptions::default()).unwrap();
    let sum: i64 = store.frames().iter().map(|&b| b as i64).sum();
    assert_eq!(sum, v["sum"].as_i64().unwrap());
}

/// V-D4RL's `split_hdf5_shards.py` cuts a file by row count (`np.array_split`); h5py wrote one
/// file of 5 episodes (the last without LAST) and the same rows cut into 12 shards named
/// `0_…`–`11_…` (string order would read `10_` before `2_`). Both load to the same store: same
/// episodes, same samples, same stacks, n-step returns and actions for every sample.
#[test]
fn cut_shards_load_like_the_whole_file() {
    let fx = fixtures();
    let cut = &fx.manifest["datasets"]["cut"];
    let load = |dir: &str| {
        let spec = resolve_dataset(dir, None).unwrap();
        FrameStore::load(&spec.files, spec.format, StoreOptions::default())
            .unwrap()
            .0
    };
    let whole = load(cut["whole_dir"].as_str().unwrap());
    let parts = load(cut["cut_dir"].as_str().unwrap());
    let lens: Vec<usize> = whole.episodes().iter().map(|e| e.len).collect();
    let expected: Vec<usize> = cut["episode_lens"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_u64().unwrap() as usize)
        .collect();
    assert_eq!(lens, expected, "the last episode, without LAST, is kept");
    assert_eq!(
        parts
            .episodes()
            .iter()
            .map(|e| (e.start, e.len))
            .collect::<Vec<_>>(),
        whole
            .episodes()
            .iter()
            .map(|e| (e.start, e.len))
            .collect::<Vec<_>>()
    );
    assert_eq!(parts.len(), whole.len());
    assert_eq!(
        whole.len() as u64,
        cut["transitions_nstep3"].as_u64().unwrap()
    );
    assert_eq!(parts.frames(), whole.frames());
    let every: Vec<usize> = (0..whole.len()).collect();
    let (a, b) = (
        whole.batch(&every, None, 0, vbpr::data::Frames::ObsAndNext),
        parts.batch(&every, None, 0, vbpr::data::Frames::ObsAndNext),
    );
    assert_eq!(a.obs, b.obs);
    assert_eq!(a.next_obs, b.next_obs);
    assert_eq!(a.action, b.action);
    assert_eq!(a.reward, b.reward);
    assert_eq!(a.discount, b.discount);
    assert_eq!(a.rows, b.rows);
    // Shards 1..=11 alone: shard 1's first rows continue an episode no file starts; they are
    // skipped (with a warning) and the other episodes are whole.
    let orphan = load(cut["orphan_dir"].as_str().unwrap());
    assert_eq!(orphan.episodes().len(), expected.len() - 1);
    assert_eq!(
        orphan.episodes().iter().map(|e| e.len).collect::<Vec<_>>(),
        expected[1..].to_vec()
    );
}

#[test]
fn shard_names_sort_in_natural_order() {
    use std::cmp::Ordering::*;
    use vbpr::data::names::natural_cmp;
    assert_eq!(natural_cmp("2_cheetah.hdf5", "10_cheetah.hdf5"), Less);
    assert_eq!(natural_cmp("a/11_x", "a/9_x"), Greater);
    assert_eq!(natural_cmp("ep10-500.npz", "ep10-500.npz"), Equal);
    assert_eq!(natural_cmp("b1", "a2"), Greater);
    assert_eq!(natural_cmp("x", "x1"), Less);
}

/// Pairs k steps apart (HOMER k = 1, DRIML k = 5) never cross an episode end: with two
/// 8-row episodes and n = 1, a 5-ahead pair exists only for rows 1..=3 of each (row + 5 ≤ 8).
#[test]
fn k_step_pairs_stay_inside_their_episode_hand_computed() {
    let store = numbered_store(&[8, 8], 1);
    let ok: Vec<usize> = (0..store.len())
        .filter(|&k| store.has_ahead(k, 5))
        .map(|k| store.sample_row(k))
        .collect();
    assert_eq!(ok, vec![1, 2, 3, 9, 10, 11]);
    let mut rng = vbpr::rng::rng_for(0, vbpr::rng::stream::TRAIN_STEP, 0);
    let ids = store.sample_ids_ahead(&mut rng, 400, 5).unwrap();
    let mut rows: Vec<usize> = ids.iter().map(|&k| store.sample_row(k)).collect();
    rows.sort();
    rows.dedup();
    assert_eq!(rows, ok, "every valid row drawn, no other");
    // Row 3: obs = frames 0,1,2; five steps later = frames 5,6,7 (the episode's last).
    let k3 = (0..store.len())
        .find(|&k| store.sample_row(k) == 3)
        .unwrap();
    let k9 = (0..store.len())
        .find(|&k| store.sample_row(k) == 9)
        .unwrap();
    let batch = store.batch_ahead(&[k3, k9], 5, None, 4);
    let plane = 3 * 16 * 16;
    let firsts = |b: &[u8]| b.chunks(plane).map(|c| c[0]).collect::<Vec<u8>>();
    assert_eq!(firsts(&batch.obs), vec![0, 1, 2, 8, 8, 8]);
    assert_eq!(firsts(&batch.next_obs), vec![5, 6, 7, 11, 12, 13]);
    assert_eq!(batch.action, vec![3.0, -3.0, 9.0, -9.0]);
    // SGI's goals: up to `steps_left` ahead, which ends at the episode's last frame — row 3 of
    // the first episode has 5 steps left, row 9 (the second's first sample) 7.
    let lefts: Vec<usize> = (0..store.len()).map(|k| store.steps_left(k)).collect();
    let by_row: Vec<usize> = (0..store.len())
        .map(|k| {
            let row = store.sample_row(k);
            8 * (row / 8 + 1) - row
        })
        .collect();
    assert_eq!(lefts, by_row);
    let goals = store.obs_ahead(&[k3, k9], &[5, 7], None, 4);
    assert_eq!(firsts(&goals), vec![5, 6, 7, 13, 14, 15]);
    // Episodes too short for the pair: none.
    assert!(numbered_store(&[4, 4], 1)
        .sample_ids_ahead(&mut rng, 1, 5)
        .is_none());
}

/// n-step returns with non-unit discounts, by hand: reward = Σᵢ γⁱ (Π_{j<i} dⱼ) rᵢ and bootstrap
/// discount γⁿ Π dⱼ, for n = 1 (V-D4RL's CQL) and n = 3 (DrQ+BC).
#[test]
fn nstep_returns_with_non_unit_discounts_hand_computed() {
    let rows = 8;
    let fb = 3 * 16 * 16;
    let discounts = vec![1.0f32, 0.5, 1.0, 0.0, 1.0, 0.25, 1.0, 1.0];
    let make = |nstep: usize| {
        let shard = ShardRows {
            path: PathBuf::from("discounts.hdf5"),
            rows,
            frame_shape: [3, 16, 16],
            action_dim: 2,
            actions: (0..rows).flat_map(|r| [r as f32, 0.0]).collect(),
            rewards: (0..rows).map(|r| r as f32).collect(),
            discounts: discounts.clone(),
            segments: vbpr::data::shard::Segments {
                episodes: vec![(0, rows)],
                ..Default::default()
            },
        };
        FrameStore::from_shards(
            vec![shard],
            vec![0u8; rows * fb],
            StoreOptions {
                frame_stack: 3,
                nstep,
                gamma: 0.9,
            },
        )
        .unwrap()
    };
    let at = |store: &FrameStore, row: usize| {
        let k = (0..store.len())
            .find(|&k| store.sample_row(k) == row)
            .unwrap();
        store.sample_return(k)
    };
    let close = |(r, d): (f32, f32), (er, ed): (f32, f32)| {
        assert!(
            (r - er).abs() < 1e-6 && (d - ed).abs() < 1e-6,
            "({r}, {d}) vs ({er}, {ed})"
        );
    };
    let one = make(1);
    close(at(&one, 1), (1.0, 0.9 * 0.5));
    close(at(&one, 3), (3.0, 0.0)); // a terminal discount stops the bootstrap
    let three = make(3);
    // Row 1: r1 + γ d1 r2 + γ² d1 d2 r3; discount γ³ d1 d2 d3.
    close(
        at(&three, 1),
        (1.0 + 0.9 * 0.5 * 2.0 + 0.81 * 0.5 * 3.0, 0.0),
    );
    // Row 4: r4 + γ d4 r5 + γ² d4 d5 r6 = 4 + 0.9·5 + 0.81·0.25·6; discount 0.729·0.25.
    close(at(&three, 4), (4.0 + 4.5 + 0.81 * 0.25 * 6.0, 0.729 * 0.25));
}
