//! The dm_control env server through vbpr's client: protocol, determinism, distractions,
//! collect → load round trip, and failures (dead server, missing Python env). Smoke-sized:
//! a rendered step costs ~35 ms on CI's CPU.

mod common;

use common::*;
use std::path::{Path, PathBuf};
use vbpr::data::{names::ShardFormat, FrameStore, StoreOptions};
use vbpr::env::server::HEARTBEAT;
use vbpr::env::{Distraction, EnvServer, EnvSpec};
use vbpr::eval::collect::{run_collect, CollectArgs};
use vbpr::eval::eval::{run_eval, EvalArgs};
use vbpr::eval::PolicySpec;

fn spec(seed: u64, distraction: &str) -> EnvSpec {
    EnvSpec::vd4rl(
        "cheetah_run",
        seed,
        Distraction::parse(distraction).unwrap(),
        None,
    )
}

/// The top rows of a cheetah frame show the sky: it moves with the camera's orientation (and
/// background), not with the cheetah, so it identifies the distraction independent of physics.
fn sky(frame: &[u8]) -> Vec<u8> {
    let (h, w) = (84, 84);
    (0..3)
        .flat_map(|c| frame[c * h * w..][..8 * w].to_vec())
        .collect()
}

#[test]
fn protocol_round_trip_and_determinism() {
    let mut a = EnvServer::spawn(&spec(3, "none")).unwrap();
    assert_eq!(a.info.action_dim, 6);
    assert_eq!(a.info.frame_shape, Some([3, 84, 84]));
    for _ in 0..100 {
        a.ping().unwrap();
    }
    let t = std::time::Instant::now();
    for _ in 0..1000 {
        a.ping().unwrap();
    }
    eprintln!("ping round trip: {:.1} µs", t.elapsed().as_secs_f64() * 1e3);
    let mut b = EnvServer::spawn(&spec(3, "none")).unwrap();
    let (oa, ob) = (a.reset().unwrap(), b.reset().unwrap());
    assert_eq!(oa, ob, "same seed, same first observation");
    // Seeds past dm_control's 2^32 limit (run-derived ones can be) wrap instead of failing.
    let mut c = EnvServer::spawn(&spec((1 << 32) + 3, "none")).unwrap();
    assert_eq!(c.reset().unwrap(), oa, "seed 2^32 + 3 acts as seed 3");
    c.close().unwrap();
    assert_eq!(oa.frame.as_ref().unwrap().len(), 3 * 84 * 84);
    for k in 0..5 {
        let action: Vec<f32> = (0..6).map(|i| ((i + k) as f32 * 0.37).sin()).collect();
        let (sa, sb) = (a.step(&action).unwrap(), b.step(&action).unwrap());
        assert_eq!(sa, sb, "step {k}");
        assert!(!sa.last);
    }
    // A wrong action length is refused by the client, the server keeps working.
    assert!(a.step(&[0.0; 3]).is_err());
    a.step(&[0.0; 6]).unwrap();
    a.close().unwrap();
}

#[test]
fn reward_is_the_sum_over_action_repeats() {
    // A constant push (0.5 in every joint, exact in f32 and f64) for 60 agent steps makes cheetah move, so rewards
    // keep coming: summing 2 physics steps per agent step (V-D4RL's action repeat) and
    // summing 1 give clearly different totals. dm_control, stepped by hand from Python with
    // the same seed, is the reference for both.
    let dir = temp_dir("repeat");
    let out = dir.join("eval.jsonl");
    let mut args = EvalArgs::new("cheetah_run", PolicySpec::Constant(0.5), out);
    args.episodes = 1;
    args.max_steps = 60;
    args.quiet = true;
    let results = run_eval(&args).unwrap();
    let script = r#"
from dm_control import suite
import numpy as np
def total(repeat, steps=60):
    env = suite.load('cheetah', 'run', task_kwargs={'random': 0}, visualize_reward=False)
    env.reset()
    t = 0.0
    for _ in range(steps * repeat):
        ts = env.step(np.full(6, 0.5))
        t += ts.reward or 0.0
    return t
print(repr(total(2)), repr(total(1)))
"#;
    let py = std::process::Command::new(python())
        .args(["-c", script])
        .env("MUJOCO_GL", "egl")
        .output()
        .unwrap();
    assert!(
        py.status.success(),
        "{}",
        String::from_utf8_lossy(&py.stderr)
    );
    let text = String::from_utf8_lossy(&py.stdout);
    let v: Vec<f64> = text
        .split_whitespace()
        .map(|x| x.parse().unwrap())
        .collect();
    let (repeat2, repeat1) = (v[0], v[1]);
    assert_eq!(results[0].length, 60);
    assert!(
        (results[0].episode_return - repeat2).abs() < 1e-9,
        "{} vs {repeat2}",
        results[0].episode_return
    );
    // The test can tell the repeats apart: twice the physics steps earn visibly more.
    assert!(
        (repeat2 - repeat1).abs() > 0.1 * repeat2.abs().max(1e-3),
        "repeat 2 {repeat2} vs repeat 1 {repeat1}"
    );
}

#[test]
fn train_distraction_is_fixed_test_changes_each_episode() {
    let first_sky = |seed: u64, d: &str| -> Vec<u8> {
        let mut s = EnvServer::spawn(&spec(seed, d)).unwrap();
        let f = sky(s.reset().unwrap().frame.as_ref().unwrap());
        s.close().unwrap();
        f
    };
    let clean = first_sky(1, "none");
    for level in ["easy", "medium", "hard"] {
        let train = format!("train:{level}:color+camera");
        let test = format!("test:{level}:color+camera");
        // Same fixed distraction for two different episode seeds and two processes.
        let t1 = first_sky(1, &train);
        let t2 = first_sky(2, &train);
        assert_eq!(t1, t2, "{train} is one distraction for every episode");
        assert_ne!(t1, clean, "{train} differs from none");
        // A new distraction each episode in test mode.
        let s1 = first_sky(1, &test);
        let s2 = first_sky(2, &test);
        assert_ne!(s1, s2, "{test} changes between episodes");
        assert_ne!(s1, clean);
        // Reproducible: the same episode seed gives the same test distraction.
        assert_eq!(s1, first_sky(1, &test));
    }
}

#[test]
fn background_distraction_uses_the_image_folder() {
    let dir = temp_dir("backgrounds");
    let script = r#"
import sys, os, numpy as np
from PIL import Image
root = sys.argv[1]
for k, name in enumerate(['bear', 'bmx-bumps', 'boat', 'boxing-fisheye']):
    d = os.path.join(root, 'JPEGImages', '480p', name)
    os.makedirs(d)
    img = np.zeros((48, 64, 3), np.uint8)
    img[..., k % 3] = 255
    img[::4] = 40 * k
    Image.fromarray(img).save(os.path.join(d, '00000.jpg'))
"#;
    let st = std::process::Command::new(python())
        .args(["-c", script])
        .arg(&dir)
        .status()
        .unwrap();
    assert!(st.success());
    let mut with_bg = spec(1, "train:easy:background");
    with_bg.backgrounds = Some(dir.clone());
    let mut s = EnvServer::spawn(&with_bg).unwrap();
    let bg = sky(s.reset().unwrap().frame.as_ref().unwrap());
    s.close().unwrap();
    let mut s = EnvServer::spawn(&spec(1, "none")).unwrap();
    let clean = sky(s.reset().unwrap().frame.as_ref().unwrap());
    s.close().unwrap();
    assert_ne!(bg, clean, "the background image shows in the sky");
    // Without a folder, asking for backgrounds is an error that says what to do.
    let err = EnvServer::spawn(&spec(1, "train:easy")).err().unwrap();
    assert!(format!("{err:#}").contains("--backgrounds"), "{err:#}");
}

#[test]
fn humanoid_camera_distraction_is_refused() {
    let s = EnvSpec::vd4rl(
        "humanoid_walk",
        0,
        Distraction::parse("train:easy:camera").unwrap(),
        None,
    );
    let err = EnvServer::spawn(&s).err().unwrap();
    assert!(
        format!("{err:#}").contains("not supported for domain humanoid"),
        "{err:#}"
    );
}

#[test]
fn collect_writes_shards_that_load_and_h5py_reads() {
    let dir = temp_dir("collect");
    let mut args = CollectArgs::new("cheetah_run", PolicySpec::Random, 3, dir.clone());
    args.max_steps = 7;
    args.shard_episodes = 2;
    args.workers = 2;
    args.level = Some(vbpr::data::names::Level::Random);
    args.quiet = true;
    let card = run_collect(&args).unwrap();
    assert_eq!(card.transitions, 21);
    assert_eq!(card.shards.len(), 2);
    let data = dir.join("main/cheetah_run/random/84px");
    // vbpr's loader, through the dataset name.
    let spec = vbpr::data::resolve_dataset("cheetah_run_random", Some(&dir)).unwrap();
    assert_eq!(spec.dir, data);
    let (store, _) =
        FrameStore::load(&spec.files, ShardFormat::Hdf5, StoreOptions::default()).unwrap();
    assert_eq!(store.rows(), 3 * 8);
    assert_eq!(store.episodes().len(), 3);
    assert_eq!(store.len(), 3 * (8 - 3));
    // h5py reads the same layout and the returns match the card.
    let script = r#"
import h5py, sys, glob, json, numpy as np
rets = []
for p in sorted(glob.glob(sys.argv[1] + '/*.hdf5')):
    f = h5py.File(p, 'r')
    assert f['observation'].dtype == np.uint8 and f['observation'].shape[1:] == (3, 84, 84)
    assert f['action'].dtype == np.float32 and f['action'].shape[1] == 6
    st = f['step_type'][:]
    r = f['reward'][:]
    starts = list(np.where(st == 0)[0]) + [len(st)]
    for a, b in zip(starts[:-1], starts[1:]):
        assert st[b - 1] == 2 and (f['action'][a] == 0).all()
        rets.append(float(r[a:b].sum()))
print(json.dumps(rets))
"#;
    let out = std::process::Command::new(python())
        .args(["-c", script])
        .arg(&data)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let rets: Vec<f64> = serde_json::from_slice(&out.stdout).unwrap();
    let mean = rets.iter().sum::<f64>() / 3.0;
    assert!(
        (mean - card.return_mean).abs() < 1e-4,
        "{mean} vs {}",
        card.return_mean
    );
    // Same seed, one worker: identical shards' returns (results do not depend on workers).
    let dir2 = temp_dir("collect-1w");
    let card2 = run_collect(&CollectArgs {
        out: dir2.to_path_buf(),
        workers: 1,
        ..args.clone()
    })
    .unwrap();
    assert_eq!(card2.return_mean, card.return_mean);
}

#[test]
fn eval_writes_one_line_per_episode_and_is_reproducible() {
    let (dir, dir2) = (temp_dir("eval"), temp_dir("eval2"));
    let (out, out2) = (dir.join("eval.jsonl"), dir2.join("eval.jsonl"));
    let cli = |out: &std::path::Path, workers: &str| {
        vbpr()
            .args([
                "eval",
                "--task",
                "cheetah_run",
                "--policy",
                "random",
                "--episodes",
                "2",
                "--max-steps",
                "4",
                "--distraction",
                "none,test:easy:color",
                "--seed",
                "7",
                "--quiet",
                "--workers",
                workers,
                "--out",
            ])
            .arg(out)
            .output()
            .unwrap()
    };
    let r = cli(&out, "2");
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
    let table = String::from_utf8_lossy(&r.stdout);
    assert!(
        table.contains("test:easy:color") && table.contains("±"),
        "{table}"
    );
    let lines = vbpr::metrics::read_jsonl(&out).unwrap();
    assert_eq!(lines.len(), 4);
    for l in &lines {
        for key in [
            "task", "mode", "level", "seed", "episode", "return", "length", "policy",
        ] {
            assert!(l.get(key).is_some(), "{key} missing in {l}");
        }
    }
    assert!(cli(&out2, "1").status.success());
    let key = |v: &serde_json::Value| {
        (
            v["distraction"].as_str().unwrap().to_string(),
            v["episode"].as_u64().unwrap(),
            v["return"].as_f64().unwrap().to_bits(),
        )
    };
    let mut a: Vec<_> = lines.iter().map(key).collect();
    let mut b: Vec<_> = vbpr::metrics::read_jsonl(&out2)
        .unwrap()
        .iter()
        .map(key)
        .collect();
    a.sort();
    b.sort();
    assert_eq!(a, b, "same seed → same returns, whatever the worker count");
}

/// How a fake server fails: it forwards the first `bytes` of vbpr's requests to the real
/// server, then stops its input (the server exits: it died) or keeps the pipe open without
/// sending more (the server waits forever: it hung).
#[derive(Clone, Copy, Debug)]
enum Fault {
    Dies,
    Hangs,
}

fn faulty_python(dir: &Path, fault: Fault, bytes: usize) -> PathBuf {
    let fake = dir.join(format!("python-{fault:?}"));
    let feed = match fault {
        Fault::Dies => format!("dd bs=1 count={bytes} status=none"),
        Fault::Hangs => format!("{{ dd bs=1 count={bytes} status=none; sleep 600; }}"),
    };
    executable(
        &fake,
        &format!("#!/bin/bash\n{feed} | \"{}\" \"$@\"\n", python().display()),
    );
    fake
}

/// Write `text` to `path` as an executable script.
fn executable(path: &Path, text: &str) {
    std::fs::write(path, text).unwrap();
    use std::os::unix::fs::PermissionsExt;
    std::fs::set_permissions(path, std::fs::Permissions::from_mode(0o755)).unwrap();
}

/// Run vbpr with a failing server and check the one-line error: the lost server
/// was restarted once (a warning), the second loss names the task and the episode, and a hang
/// ends by the deadline rather than never.
fn run_with_fault(args: &[&str], fault: Fault, bytes: usize, dir: &Path) -> String {
    let t = std::time::Instant::now();
    let r = vbpr()
        .args(args)
        .env("VBPR_PYTHON", faulty_python(dir, fault, bytes))
        // A hang (in a step or a later episode's INIT: the first bytes fed through cover the
        // server's start) ends by a 6 s deadline; the start has its own, generous one, so a
        // loaded machine that takes seconds to start Python cannot fail the test.
        .env("VBPR_ENV_TIMEOUT", "6")
        .env("VBPR_ENV_INIT_TIMEOUT", "120")
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&r.stderr).to_string();
    assert_eq!(r.status.code(), Some(1), "{fault:?}: {stderr}");
    assert!(
        t.elapsed().as_secs() < 120,
        "{fault:?} took {:?}",
        t.elapsed()
    );
    let errors: Vec<&str> = stderr.lines().filter(|l| l.starts_with("error:")).collect();
    assert_eq!(errors.len(), 1, "{fault:?}: {stderr}");
    let what = match fault {
        Fault::Dies => "died",
        Fault::Hangs => "stopped answering",
    };
    assert!(
        errors[0].contains("cheetah_run episode")
            && errors[0].contains(what)
            && errors[0].contains("after one restart"),
        "{fault:?}: {stderr}"
    );
    assert!(
        stderr.contains("warning:") && stderr.contains("restarting it once"),
        "{fault:?}: {stderr}"
    );
    stderr
}

/// A run suspended and continued (Ctrl-Z then `fg`, `kill -STOP` / `-CONT`, a laptop asleep)
/// while a request is in flight does not find the request late: the deadline counts only time
/// vbpr ran. vbpr alone is stopped, for longer than the 2 s step deadline, again and again
/// while it evaluates (the server answers meanwhile); before, the first stop that landed in a
/// step killed the server.
#[test]
fn a_suspended_and_continued_run_keeps_its_env_server() {
    let dir = temp_dir("suspended");
    let out = dir.join("eval.jsonl");
    let mut child = vbpr()
        .args([
            "eval",
            "--task",
            "cheetah_run",
            "--policy",
            "zero",
            "--episodes",
            "2",
            "--max-steps",
            "40",
            "--workers",
            "1",
            "--quiet",
            "--out",
            out.to_str().unwrap(),
        ])
        .env("VBPR_ENV_TIMEOUT", "2")
        .env("VBPR_ENV_INIT_TIMEOUT", "120")
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let pid = child.id().to_string();
    let signal = |sig: &str| {
        std::process::Command::new("kill")
            .args([sig, &pid])
            .status()
            .unwrap();
    };
    let mut stops = 0;
    while child.try_wait().unwrap().is_none() && stops < 40 {
        std::thread::sleep(std::time::Duration::from_millis(1000));
        signal("-STOP");
        std::thread::sleep(std::time::Duration::from_millis(2500));
        signal("-CONT");
        stops += 1;
    }
    let r = child.wait_with_output().unwrap();
    let stderr = String::from_utf8_lossy(&r.stderr);
    assert!(stops >= 2, "stopped {stops} times only");
    assert_eq!(r.status.code(), Some(0), "{stderr}");
    assert!(!stderr.contains("restarting"), "{stderr}");
    assert_eq!(vbpr::metrics::read_jsonl(&out).unwrap().len(), 2);
}

#[test]
fn a_lost_eval_server_is_restarted_once_then_a_clear_error_and_results_so_far_stay() {
    for fault in [Fault::Dies, Fault::Hangs] {
        let dir = temp_dir(&format!("eval-{fault:?}"));
        let out = dir.join("eval.jsonl");
        let out_s = out.to_string_lossy().to_string();
        run_with_fault(
            &[
                "eval",
                "--task",
                "cheetah_run",
                "--policy",
                "zero",
                "--episodes",
                "20",
                "--max-steps",
                "3",
                "--quiet",
                "--out",
                &out_s,
            ],
            fault,
            1400,
            &dir,
        );
        // Episodes finished before the second loss are on disk, each once.
        let done = vbpr::metrics::read_jsonl(&out).unwrap();
        assert!(
            !done.is_empty() && done.len() < 20,
            "{fault:?}: {} episodes kept",
            done.len()
        );
        let mut eps: Vec<u64> = done
            .iter()
            .map(|l| l["episode"].as_u64().unwrap())
            .collect();
        eps.sort();
        eps.dedup();
        assert_eq!(eps.len(), done.len(), "{fault:?}: an episode written twice");
    }
}

#[test]
fn a_lost_collect_server_leaves_only_complete_shards() {
    for fault in [Fault::Dies, Fault::Hangs] {
        let dir = temp_dir(&format!("collect-{fault:?}"));
        let data = dir.join("data");
        let data_s = data.to_string_lossy().to_string();
        run_with_fault(
            &[
                "collect",
                "--task",
                "cheetah_run",
                "--policy",
                "zero",
                "--episodes",
                "20",
                "--max-steps",
                "3",
                "--shard-episodes",
                "2",
                "--quiet",
                "--out",
                &data_s,
            ],
            fault,
            1400,
            &dir,
        );
        assert!(
            !data.join("dataset_card.json").exists(),
            "{fault:?}: an interrupted collection has no card"
        );
        // Every file that looks like a shard is one: whole episodes, readable.
        let shards = vbpr::data::names::list_shards(&data, vbpr::data::ShardFormat::Hdf5).unwrap();
        assert!(!shards.is_empty(), "{fault:?}: the first shards are kept");
        for s in &shards {
            let rows = vbpr::data::hdf5_shard::inspect(s).unwrap();
            assert_eq!(rows.segments.episodes.len(), 2, "{}", s.display());
            assert_eq!(rows.segments.open_tail, None);
        }
    }
}

#[test]
fn a_lost_server_during_training_evaluation_stops_training_with_its_metrics_kept() {
    let fx = fixtures();
    for fault in [Fault::Dies, Fault::Hangs] {
        let dir = temp_dir(&format!("train-{fault:?}"));
        let run = dir.join("run");
        let data_dir = fx.data_dir().to_string_lossy().to_string();
        let run_s = run.to_string_lossy().to_string();
        run_with_fault(
            &[
                "train",
                "--algo",
                "bc",
                "--dataset",
                "cheetah_run_medium_expert",
                "--data-dir",
                &data_dir,
                "--task",
                "cheetah_run",
                "--steps",
                "6",
                "--batch-size",
                "4",
                "--eval-every",
                "2",
                "--eval-episodes",
                "6",
                "--eval-max-steps",
                "3",
                "--device",
                "cpu",
                "--quiet",
                "--out",
                &run_s,
            ],
            fault,
            600,
            &dir,
        );
        // Each evaluation starts its own servers: with ~2 episodes' worth of requests per
        // server, the evaluation at update 0 (6 episodes) loses its server, restarts it once,
        // loses it again and stops the run. The episodes finished before are kept, each once.
        let evals = vbpr::metrics::read_jsonl(&run.join("eval.jsonl")).unwrap_or_default();
        assert!(!evals.is_empty() && evals.len() < 6, "{fault:?}: {evals:?}");
        let mut eps: Vec<u64> = evals
            .iter()
            .map(|l| l["episode"].as_u64().unwrap())
            .collect();
        eps.dedup();
        assert_eq!(eps.len(), evals.len(), "{fault:?}: {evals:?}");
        assert!(run.join("config.json").is_file());
    }
}

#[test]
fn missing_python_env_says_what_to_run() {
    let r = vbpr()
        .args([
            "eval",
            "--task",
            "cheetah_run",
            "--policy",
            "zero",
            "--episodes",
            "1",
            "--quiet",
            "--out",
            "/tmp/vbpr-never.jsonl",
        ])
        .env("VBPR_PYTHON", "/nonexistent/python")
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&r.stderr);
    assert_eq!(r.status.code(), Some(1));
    assert!(
        stderr.contains("scripts/setup.sh") && stderr.lines().count() == 1,
        "{stderr}"
    );
}

#[test]
fn a_missing_gl_says_what_to_run() {
    // An unusable MUJOCO_GL stands in for missing GL libraries: dm_control cannot load.
    let r = vbpr()
        .args([
            "eval",
            "--task",
            "cheetah_run",
            "--policy",
            "zero",
            "--episodes",
            "1",
            "--quiet",
            "--out",
        ])
        .arg(temp_dir("gl").join("e.jsonl"))
        .env("MUJOCO_GL", "bogus")
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&r.stderr);
    assert_eq!(r.status.code(), Some(1), "{stderr}");
    let errors: Vec<&str> = stderr.lines().filter(|l| l.starts_with("error:")).collect();
    assert_eq!(errors.len(), 1, "{stderr}");
    assert!(
        errors[0].contains("MUJOCO_GL=bogus") && errors[0].contains("scripts/setup.sh"),
        "{stderr}"
    );
}

/// `kill -9` a `vbpr train` with evaluation on, between checkpoints and after an evaluation
/// that the last checkpoint does not cover, then `--resume`: the metrics and eval lines equal an
/// uninterrupted run's (no duplicates, no gaps), the evaluation that had finished is not run
/// again, and the final losses and returns are the same.
#[test]
fn train_killed_between_checkpoints_resumes_to_the_uninterrupted_result() {
    let fx = fixtures();
    let dir = temp_dir("kill-resume");
    let data_dir = fx.data_dir().to_string_lossy().to_string();
    let args = |out: &Path| -> Vec<String> {
        [
            "train",
            "--algo",
            "bc",
            "--dataset",
            "cheetah_run_medium_expert",
            "--data-dir",
            &data_dir,
            "--task",
            "cheetah_run",
            "--steps",
            "16",
            "--batch-size",
            "4",
            "--eval-every",
            "4",
            "--eval-episodes",
            "2",
            "--eval-max-steps",
            "3",
            "--device",
            "cpu",
            "--quiet",
            "--config",
        ]
        .iter()
        .map(|s| s.to_string())
        .chain([
            dir.join("small.json").to_string_lossy().to_string(),
            "--out".into(),
            out.to_string_lossy().to_string(),
        ])
        .collect()
    };
    std::fs::write(
        dir.join("small.json"),
        r#"{"hidden_dim": 16, "log_every": 1, "checkpoint_every": 8, "zeta_every": 8, "zeta_batch": 8}"#,
    )
    .unwrap();
    let whole = dir.join("whole");
    let r = vbpr().args(args(&whole)).output().unwrap();
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));

    // Kill as soon as the evaluation at update 12 is complete (checkpoint at 8).
    let cut = dir.join("cut");
    let mut child = vbpr()
        .args(args(&cut))
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let evals_at = |run: &Path, u: u64| {
        std::fs::read_to_string(run.join("eval.jsonl"))
            .unwrap_or_default()
            .lines()
            .filter_map(|l| serde_json::from_str::<serde_json::Value>(l).ok())
            .filter(|v| v["update"].as_u64() == Some(u))
            .count()
    };
    let t = std::time::Instant::now();
    while evals_at(&cut, 12) < 2 {
        assert!(
            child.try_wait().unwrap().is_none(),
            "the run ended before it could be killed"
        );
        assert!(t.elapsed().as_secs() < 120, "no evaluation at update 12");
        std::thread::sleep(std::time::Duration::from_millis(5));
    }
    child.kill().unwrap(); // SIGKILL
    let status = child.wait().unwrap();
    assert!(!status.success(), "killed before finishing");
    let latest = vbpr::checkpoint::latest(&cut).expect("a checkpoint before the kill");
    let state: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(latest.join("state.json")).unwrap()).unwrap();
    let at = state["update"].as_u64().unwrap();
    assert!(
        at < 16,
        "killed between checkpoints (last checkpoint at {at})"
    );

    let mut resume = args(&cut);
    resume.push("--resume".into());
    let r = vbpr().args(&resume).output().unwrap();
    let stderr = String::from_utf8_lossy(&r.stderr);
    assert!(r.status.success(), "{stderr}");
    assert!(
        !stderr.contains("eval at update 12:"),
        "the finished evaluation at 12 ran again: {stderr}"
    );
    let read = |run: &Path, file: &str| vbpr::metrics::read_jsonl(&run.join(file)).unwrap();
    // Same losses at every update, once each.
    let losses = |run: &Path| -> Vec<(u64, f64)> {
        read(run, "metrics.jsonl")
            .iter()
            .map(|l| {
                (
                    l["update"].as_u64().unwrap(),
                    l["actor_loss"].as_f64().unwrap(),
                )
            })
            .collect()
    };
    assert_eq!(losses(&cut), losses(&whole));
    assert_eq!(losses(&whole).len(), 16);
    // Same evaluation results: each (update, episode) once, equal returns.
    let evals = |run: &Path| -> Vec<(u64, u64, String)> {
        let mut v: Vec<(u64, u64, String)> = read(run, "eval.jsonl")
            .iter()
            .map(|l| {
                (
                    l["update"].as_u64().unwrap(),
                    l["episode"].as_u64().unwrap(),
                    format!("{}", l["return"]),
                )
            })
            .collect();
        v.sort();
        v
    };
    assert_eq!(evals(&cut), evals(&whole));
    assert_eq!(
        evals(&whole).len(),
        5 * 2,
        "updates 0, 4, 8, 12, 16 × 2 episodes"
    );
}

/// `vbpr demo --quick` (shrunk further) runs every stage through the binary and writes its
/// table and figure.
#[test]
fn demo_quick_runs_every_stage_and_writes_its_summary() {
    let out = temp_dir("demo-quick");
    let r = vbpr()
        .args([
            "demo",
            "--quick",
            "--episodes",
            "2",
            "--episode-steps",
            "30",
            "--bpr-steps",
            "4",
            "--agent-steps",
            "4",
            "--eval-episodes",
            "2",
            "--device",
            "cpu",
            "--out",
        ])
        .arg(&out)
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&r.stderr);
    assert!(r.status.success(), "{stderr}");
    for stage in ["demo 1/4", "demo 2/4", "demo 3/4", "demo 4/4"] {
        assert!(stderr.contains(stage), "{stage}: {stderr}");
    }
    let md = std::fs::read_to_string(out.join("summary.md")).unwrap();
    assert!(md.contains("| random policy, none |"), "{md}");
    assert!(md.contains("DrQ+BC on BPR, none"), "{md}");
    assert!(
        md.contains("DrQ+BC on BPR, train:easy:color+camera"),
        "{md}"
    );
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("summary.json")).unwrap()).unwrap();
    assert_eq!(
        summary["curve"].as_array().unwrap().len(),
        3,
        "updates 0, 2, 4"
    );
    assert_eq!(summary["random"]["episodes"], 2);
    let png = image::open(out.join("demo.png")).unwrap();
    assert_eq!((png.width(), png.height()), (1300, 480));
    assert_eq!(
        String::from_utf8_lossy(&r.stdout),
        md.clone()
            + &format!(
                "results in {} (summary.md, summary.json, demo.png)\n",
                out.display()
            )
    );
}

/// The subcommands no other test runs through the binary: synth (then inspect), bench,
/// behaviour train, sweep with the real binary (pretraining, two agents, evaluation) and report
/// on what it wrote — so a renamed flag or a broken command cannot land.
#[test]
fn remaining_subcommands_run_through_the_binary() {
    let fx = fixtures();
    let dir = temp_dir("subcommands");
    let ok = |args: &[&str]| -> String {
        let r = vbpr().args(args).output().unwrap();
        assert!(
            r.status.success(),
            "{args:?}: {}",
            String::from_utf8_lossy(&r.stderr)
        );
        String::from_utf8_lossy(&r.stdout).to_string()
    };
    let p = |q: &Path| q.to_string_lossy().to_string();
    // synth → inspect.
    let synth = dir.join("synth");
    ok(&["synth", "--out", &p(&synth)]);
    let shown = vbpr()
        .args(["inspect", "--dataset", &p(&synth)])
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&shown.stdout).to_string()
        + &String::from_utf8_lossy(&shown.stderr);
    assert!(
        shown.status.success() && text.contains("transitions"),
        "{text}"
    );
    // bench: one JSON line per measurement.
    let out = ok(&[
        "bench",
        "--benches",
        "batch",
        "--batch-sizes",
        "4",
        "--warmup",
        "0",
        "--steps",
        "1",
        "--load-shards",
        "0",
    ]);
    let line: serde_json::Value = serde_json::from_str(out.lines().last().unwrap()).unwrap();
    assert_eq!(line["bench"], "batch");
    assert!(line["updates_per_s"].as_f64().unwrap() > 0.0);
    // behaviour train: one small ARS iteration, its returns and policy.
    let ars_cfg = dir.join("ars.json");
    std::fs::write(
        &ars_cfg,
        r#"{"directions": 2, "top": 1, "episode_steps": 10, "eval_every": 1, "eval_episodes": 1, "workers": 1}"#,
    )
    .unwrap();
    let ars = dir.join("ars");
    ok(&[
        "behaviour",
        "train",
        "--task",
        "cheetah_run",
        "--budget",
        "1",
        "--config",
        &p(&ars_cfg),
        "--out",
        &p(&ars),
    ]);
    assert_eq!(
        vbpr::metrics::read_jsonl(&ars.join("returns.jsonl"))
            .unwrap()
            .len(),
        1
    );
    assert!(ars.join("ars_policy.json").is_file());
    // sweep with the real binary, then report on it.
    let sweep_cfg = dir.join("sweep.json");
    std::fs::write(
        &sweep_cfg,
        serde_json::json!({
            "name": "tiny",
            "datasets": ["cheetah_run_medium_expert"],
            "data_dir": fx.data_dir(),
            "methods": ["bc", "bpr+bc"],
            "seeds": [0],
            "eval_modes": ["none"],
            "device": "cpu",
            "pretrain": {"steps": 2, "batch_size": 4, "zeta_batch": 8},
            "train": {"steps": 2, "batch_size": 4, "eval_every": 2, "eval_episodes": 1,
                      "eval_max_steps": 3, "hidden_dim": 16, "zeta_batch": 8}
        })
        .to_string(),
    )
    .unwrap();
    let sweep = dir.join("sweep");
    ok(&[
        "sweep",
        "--config",
        &p(&sweep_cfg),
        "--out",
        &p(&sweep),
        "--quiet",
    ]);
    let md = ok(&["report", &p(&sweep), "--format", "md"]);
    assert!(md.contains("bc → bpr+bc"), "{md}");
    assert!(sweep.join("report.md").is_file());
    assert!(
        md.contains("](figures/"),
        "report.md embeds its figures: {md}"
    );
}

/// Spawn `vbpr ARGS` in its own process group, wait until `ready()` holds, then SIGKILL the
/// whole group (a crash, or Ctrl-C of a terminal) and return — proving that the kill landed on
/// a live, unfinished run: the child ended by SIGKILL (not by finishing first), `unfinished()`
/// holds after the kill, and no env server the run started outlives it.
fn kill_when(args: &[String], ready: impl Fn() -> bool, unfinished: impl Fn() -> bool) {
    use std::os::unix::process::{CommandExt, ExitStatusExt};
    // Every process the run starts inherits this mark: how its env servers are found below.
    let mark = format!("kill-{}-{}", std::process::id(), args.join(" ").len());
    let mut cmd = vbpr();
    cmd.args(args)
        .env("VBPR_TEST_MARK", &mark)
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .process_group(0);
    let mut child = cmd.spawn().unwrap();
    let t = std::time::Instant::now();
    while !ready() {
        assert!(
            child.try_wait().unwrap().is_none(),
            "{args:?} ended before it could be killed"
        );
        assert!(t.elapsed().as_secs() < 300, "{args:?}: never ready");
        std::thread::sleep(std::time::Duration::from_millis(5));
    }
    // kill(2) directly: procps-ng 4.0's `kill -9 -PGID` signals the wrong group (seen here: it
    // called kill(-2, SIGKILL) for `kill -9 -20568`).
    // SAFETY: kill(2) on the child's own process group (it is the group's leader).
    unsafe {
        libc::kill(-(child.id() as i32), libc::SIGKILL);
    }
    let status = child.wait().unwrap();
    assert_eq!(
        status.signal(),
        Some(libc::SIGKILL),
        "{args:?} was not alive when killed: {status}"
    );
    assert!(unfinished(), "{args:?} had finished its work when killed");
    // Env servers run in process groups of their own; they must end with the run (their
    // stdin closes), not linger.
    let marked = || -> Vec<String> {
        std::fs::read_dir("/proc")
            .unwrap()
            .filter_map(|e| e.ok())
            .filter(|e| e.file_name().to_string_lossy().parse::<u32>().is_ok())
            .filter(|e| {
                std::fs::read(e.path().join("environ"))
                    .map(|env| {
                        env.split(|&b| b == 0)
                            .any(|kv| kv == format!("VBPR_TEST_MARK={mark}").as_bytes())
                    })
                    .unwrap_or(false)
            })
            .map(|e| e.file_name().to_string_lossy().to_string())
            .collect()
    };
    let t = std::time::Instant::now();
    while !marked().is_empty() && t.elapsed().as_secs() < 20 {
        std::thread::sleep(std::time::Duration::from_millis(50));
    }
    assert!(
        marked().is_empty(),
        "{args:?}: processes outlived the kill: {:?}",
        marked()
    );
}

fn lines(path: &Path) -> Vec<serde_json::Value> {
    vbpr::metrics::read_jsonl(path).unwrap_or_default()
}

/// `behaviour train` killed between checkpoints resumes to the uninterrupted run's returns.
#[test]
fn behaviour_train_killed_mid_run_resumes_to_the_uninterrupted_result() {
    let dir = temp_dir("ars-kill");
    let cfg = dir.join("ars.json");
    std::fs::write(
        &cfg,
        r#"{"directions": 2, "top": 1, "episode_steps": 20, "eval_every": 3, "eval_episodes": 1, "workers": 1}"#,
    )
    .unwrap();
    let args = |out: &Path| -> Vec<String> {
        [
            "behaviour",
            "train",
            "--task",
            "cheetah_run",
            "--budget",
            "9",
            "--quiet",
            "--config",
        ]
        .iter()
        .map(|s| s.to_string())
        .chain([
            cfg.to_string_lossy().to_string(),
            "--out".into(),
            out.to_string_lossy().to_string(),
        ])
        .collect()
    };
    let whole = dir.join("whole");
    let r = vbpr().args(args(&whole)).output().unwrap();
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
    let cut = dir.join("cut");
    // Past the checkpoint at iteration 3, before the one at 6.
    kill_when(
        &args(&cut),
        || lines(&cut.join("returns.jsonl")).len() >= 4,
        || lines(&cut.join("returns.jsonl")).len() < 9,
    );
    let mut resume = args(&cut);
    resume.push("--resume".into());
    let r = vbpr().args(&resume).output().unwrap();
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
    let strip = |run: &Path| -> Vec<String> {
        lines(&run.join("returns.jsonl"))
            .into_iter()
            .map(|mut l| {
                l.as_object_mut().unwrap().remove("wall_s");
                l.to_string()
            })
            .collect()
    };
    assert_eq!(strip(&cut), strip(&whole));
    assert_eq!(strip(&whole).len(), 9);
}

/// A sweep killed while one of its runs trains, then run again: finished runs are skipped, the
/// interrupted one resumes, and every run's losses and returns equal an uninterrupted sweep's.
#[test]
fn sweep_killed_mid_run_resumes_to_the_uninterrupted_result() {
    let fx = fixtures();
    let dir = temp_dir("sweep-kill");
    let cfg = dir.join("sweep.json");
    std::fs::write(
        &cfg,
        serde_json::json!({
            "name": "kill",
            "datasets": ["cheetah_run_medium_expert"],
            "data_dir": fx.data_dir(),
            "methods": ["bc", "bpr+bc"],
            "seeds": [0],
            "eval_modes": ["none"],
            "device": "cpu",
            "pretrain": {"steps": 4, "batch_size": 4, "zeta_batch": 8, "checkpoint_every": 2, "log_every": 1},
            "train": {"steps": 12, "batch_size": 4, "eval_every": 6, "eval_episodes": 1,
                      "eval_max_steps": 3, "hidden_dim": 16, "zeta_batch": 8, "log_every": 1,
                      "checkpoint_every": 4}
        })
        .to_string(),
    )
    .unwrap();
    let args = |out: &Path| -> Vec<String> {
        vec![
            "sweep".into(),
            "--config".into(),
            cfg.to_string_lossy().to_string(),
            "--out".into(),
            out.to_string_lossy().to_string(),
            "--quiet".into(),
        ]
    };
    let whole = dir.join("whole");
    let r = vbpr().args(args(&whole)).output().unwrap();
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
    let cut = dir.join("cut");
    let runs = |root: &Path| -> Vec<std::path::PathBuf> {
        let d = root.join("cheetah_run_medium_expert");
        let mut v: Vec<_> = std::fs::read_dir(&d)
            .map(|r| r.map(|e| e.unwrap().path()).collect())
            .unwrap_or_default();
        v.sort();
        v
    };
    // Kill once some agent run is past its first checkpoint (update 4).
    kill_when(
        &args(&cut),
        || {
            runs(&cut).iter().any(|r| {
                !r.file_name().unwrap().to_string_lossy().starts_with("bpr-")
                    && lines(&r.join("metrics.jsonl")).len() >= 5
            })
        },
        // The sweep had runs left: not every one of its three runs has a summary.
        || {
            let finished = runs(&cut)
                .iter()
                .filter(|r| r.join("summary.json").is_file())
                .count();
            finished < 3
        },
    );
    let r = vbpr().args(args(&cut)).output().unwrap();
    assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
    let losses = |run: &Path, key: &str| -> Vec<String> {
        let (file, x) = if run
            .file_name()
            .unwrap()
            .to_string_lossy()
            .starts_with("bpr-")
        {
            ("metrics.jsonl", "step")
        } else {
            ("metrics.jsonl", "update")
        };
        lines(&run.join(file))
            .iter()
            .map(|l| format!("{} {}", l[x], l[key]))
            .collect()
    };
    let (a, b) = (runs(&whole), runs(&cut));
    assert_eq!(a.len(), 3, "{a:?}");
    assert_eq!(
        a.iter()
            .map(|p| p.file_name().unwrap().to_owned())
            .collect::<Vec<_>>(),
        b.iter()
            .map(|p| p.file_name().unwrap().to_owned())
            .collect::<Vec<_>>()
    );
    for (w, c) in a.iter().zip(&b) {
        let key = if w.file_name().unwrap().to_string_lossy().starts_with("bpr-") {
            "loss_last"
        } else {
            "actor_loss"
        };
        assert_eq!(losses(c, key), losses(w, key), "{}", w.display());
        let evals = |run: &Path| -> Vec<String> {
            let mut v: Vec<String> = lines(&run.join("eval.jsonl"))
                .iter()
                .map(|l| format!("{} {} {}", l["update"], l["episode"], l["return"]))
                .collect();
            v.sort();
            v
        };
        assert_eq!(evals(c), evals(w), "{}", w.display());
    }
}

/// Within an episode a distraction stays as drawn at reset (test mode draws per episode, not per
/// step): with zero actions the sky region (it follows the camera, not the physics) barely moves
/// over 5 steps, while two episodes' draws differ clearly — at medium and hard.
#[test]
fn distractions_are_static_within_an_episode() {
    let mad = |a: &[u8], b: &[u8]| {
        a.iter()
            .zip(b)
            .map(|(x, y)| (*x as f64 - *y as f64).abs())
            .sum::<f64>()
            / a.len() as f64
    };
    for level in ["medium", "hard"] {
        let d = format!("test:{level}:color+camera");
        let episode = |seed: u64| -> (Vec<u8>, Vec<u8>) {
            let mut s = EnvServer::spawn(&spec(seed, &d)).unwrap();
            let first = sky(s.reset().unwrap().frame.as_ref().unwrap());
            let mut last = first.clone();
            for _ in 0..5 {
                last = sky(s.step(&[0.0; 6]).unwrap().obs.frame.as_ref().unwrap());
            }
            s.close().unwrap();
            (first, last)
        };
        let (a0, a5) = episode(1);
        let (b0, _) = episode(2);
        let (within, across) = (mad(&a0, &a5), mad(&a0, &b0));
        assert!(
            within * 5.0 < across,
            "{d}: within an episode {within:.2}, between episodes {across:.2}"
        );
    }
}

/// `vbpr eval` on the Gymnasium MuJoCo tasks of the D4RL half: state only, every line with the
/// D4RL normalised score of its return (D4RL's reference returns), episodes that end when the
/// robot falls (Hopper under zero torque), and the same returns for the same seed.
#[test]
fn eval_on_gymnasium_tasks_reports_d4rl_normalised_scores() {
    let dir = temp_dir("gym-eval");
    let run = |task: &str, policy: &str, out: &Path, steps: &str| {
        let r = vbpr()
            .args([
                "eval",
                "--task",
                task,
                "--policy",
                policy,
                "--episodes",
                "2",
            ])
            .args(["--max-steps", steps, "--quiet", "--out"])
            .arg(out)
            .output()
            .unwrap();
        assert!(r.status.success(), "{}", String::from_utf8_lossy(&r.stderr));
        lines(out)
    };
    let a = run("HalfCheetah-v5", "random", &dir.join("a.jsonl"), "30");
    let b = run("HalfCheetah-v5", "random", &dir.join("b.jsonl"), "30");
    assert_eq!(a.len(), 2);
    for (x, y) in a.iter().zip(&b) {
        assert_eq!(x["return"], y["return"]);
        let ret = x["return"].as_f64().unwrap();
        let want = 100.0 * (ret + 280.178953) / (12135.0 + 280.178953);
        let got = x["normalized_score"].as_f64().unwrap();
        assert!((got - want).abs() < 1e-9, "{got} vs {want}");
        assert_eq!(x["length"], 30);
    }
    let hop = run("Hopper-v5", "zero", &dir.join("h.jsonl"), "1000");
    assert!(hop[0]["length"].as_u64().unwrap() < 1000, "{hop:?}");
    // Hopper and Walker2d through the binary, scored with D4RL's reference returns
    // (`infos.py`: hopper random −20.272305, expert 3234.3; walker2d 1.629008, 4592.3); a
    // random walker falls long before the time limit.
    let walk = run("Walker2d-v5", "random", &dir.join("w.jsonl"), "1000");
    for (lines, (lo, hi)) in [(&hop, (-20.272305, 3234.3)), (&walk, (1.629008, 4592.3))] {
        for x in lines.iter() {
            let ret = x["return"].as_f64().unwrap();
            let want = 100.0 * (ret - lo) / (hi - lo);
            let got = x["normalized_score"].as_f64().unwrap();
            assert!((got - want).abs() < 1e-9, "{got} vs {want}: {x}");
        }
    }
    assert!(
        walk.iter().all(|x| x["length"].as_u64().unwrap() < 1000),
        "{walk:?}"
    );
}

/// A stand-in for the env's Python: `prelude` (bash) runs first, then the real server.
fn python_after(dir: &Path, name: &str, prelude: &str) -> PathBuf {
    let fake = dir.join(name);
    executable(
        &fake,
        &format!(
            "#!/bin/bash\n{prelude}\nexec \"{}\" \"$@\"\n",
            python().display()
        ),
    );
    fake
}

/// One zero-policy episode of 3 steps with `python` as the env's Python: (exit code, stderr,
/// seconds taken).
fn eval_with_python(dir: &Path, python: &Path, env: &[(&str, &str)]) -> (Option<i32>, String, f64) {
    let out = dir.join("eval.jsonl");
    let t = std::time::Instant::now();
    let mut cmd = vbpr();
    cmd.args([
        "eval",
        "--task",
        "cheetah_run",
        "--policy",
        "zero",
        "--episodes",
        "1",
    ])
    .args(["--max-steps", "3", "--workers", "1", "--quiet", "--out"])
    .arg(&out)
    .env("VBPR_PYTHON", python);
    for k in [
        "VBPR_ENV_TIMEOUT",
        "VBPR_ENV_INIT_TIMEOUT",
        "VBPR_ENV_HEARTBEAT_TIMEOUT",
    ] {
        cmd.env_remove(k);
    }
    for (k, v) in env {
        cmd.env(k, v);
    }
    let r = cmd.output().unwrap();
    let stderr = String::from_utf8_lossy(&r.stderr).to_string();
    (r.status.code(), stderr, t.elapsed().as_secs_f64())
}

/// A server that never answers its INIT (here: a process that reads nothing and says
/// nothing) is found by its silence, with the default settings, in under a minute — the
/// restart included — as one error line; before the heartbeat, 600 s (300 s deadline + one
/// restart).
#[test]
fn a_server_that_never_answers_its_init_fails_within_a_minute_in_one_line() {
    let dir = temp_dir("init-wedged");
    let wedged = dir.join("python-wedged");
    executable(&wedged, "#!/bin/bash\nexec sleep 600\n");
    let (code, stderr, secs) = eval_with_python(&dir, &wedged, &[]);
    assert_eq!(code, Some(1), "{stderr}");
    assert!(secs < 60.0, "found after {secs:.0} s: {stderr}");
    let errors: Vec<&str> = stderr.lines().filter(|l| l.starts_with("error:")).collect();
    assert_eq!(errors.len(), 1, "{stderr}");
    assert!(
        errors[0].contains("cheetah_run")
            && errors[0].contains("no heartbeat for 20 s")
            && errors[0].contains("$VBPR_ENV_HEARTBEAT_TIMEOUT"),
        "{stderr}"
    );
}

/// Slow is not wedged: a start that takes 6 s but beats every second is waited for under a
/// 3 s heartbeat window (and the beats stay out of the output), while the same 6 s of silence
/// is killed as hung.
#[test]
fn a_slow_start_that_beats_is_waited_for_and_a_silent_one_is_not() {
    let dir = temp_dir("init-slow");
    let window = [("VBPR_ENV_HEARTBEAT_TIMEOUT", "3")];
    let beating = python_after(
        &dir,
        "python-slow-beating",
        &format!("for i in 1 2 3 4 5 6; do echo '{HEARTBEAT}' >&2; sleep 1; done"),
    );
    let (code, stderr, _) = eval_with_python(&dir, &beating, &window);
    assert_eq!(code, Some(0), "{stderr}");
    assert!(
        !stderr.contains("restarting") && !stderr.contains(HEARTBEAT),
        "{stderr}"
    );
    assert_eq!(
        vbpr::metrics::read_jsonl(&dir.join("eval.jsonl"))
            .unwrap()
            .len(),
        1
    );

    let silent = python_after(&dir, "python-slow-silent", "sleep 6");
    let (code, stderr, _) = eval_with_python(&dir, &silent, &window);
    assert_eq!(code, Some(1), "{stderr}");
    assert!(stderr.contains("no heartbeat for 3 s"), "{stderr}");
}
