//! The dm_control env server through vbpr's client: protocol, determinism, distractions,
//! collect → load round trip, and failures (dead server, missing Python env). Smoke-sized:
//! a rendered step costs ~35 ms on CI's CPU.

mod common;

use common::*;
use vbpr::data::{names::ShardFormat, FrameStore, StoreOptions};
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
    // Cross-check against dm_control called directly from Python with the same seed.
    let out = temp_dir("repeat").join("eval.jsonl");
    let mut args = EvalArgs::new("cheetah_run", PolicySpec::Zero, out);
    args.episodes = 1;
    args.max_steps = 6;
    args.quiet = true;
    let results = run_eval(&args).unwrap();
    let script = r#"
from dm_control import suite
import numpy as np
env = suite.load('cheetah', 'run', task_kwargs={'random': 0}, visualize_reward=False)
env.reset()
total = 0.0
for _ in range(6 * 2):
    ts = env.step(np.zeros(6))
    total += ts.reward or 0.0
print(repr(total))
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
    let direct: f64 = String::from_utf8_lossy(&py.stdout).trim().parse().unwrap();
    assert_eq!(results[0].length, 6);
    assert!(
        (results[0].episode_return - direct).abs() < 1e-9,
        "{} vs {direct}",
        results[0].episode_return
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
    // Same fixed distraction for two different episode seeds and two processes.
    let t1 = first_sky(1, "train:easy:color+camera");
    let t2 = first_sky(2, "train:easy:color+camera");
    assert_eq!(t1, t2, "train:easy is one distraction for every episode");
    assert_ne!(t1, clean, "train:easy differs from none");
    // A new distraction each episode in test mode.
    let s1 = first_sky(1, "test:easy:color+camera");
    let s2 = first_sky(2, "test:easy:color+camera");
    assert_ne!(s1, s2, "test:easy changes between episodes");
    assert_ne!(s1, clean);
    // Reproducible: the same episode seed gives the same test distraction.
    assert_eq!(s1, first_sky(1, "test:easy:color+camera"));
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
        out: dir2,
        workers: 1,
        ..args.clone()
    })
    .unwrap();
    assert_eq!(card2.return_mean, card.return_mean);
}

#[test]
fn eval_writes_one_line_per_episode_and_is_reproducible() {
    let out = temp_dir("eval").join("eval.jsonl");
    let out2 = temp_dir("eval2").join("eval.jsonl");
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

#[test]
fn a_dying_server_is_a_clear_error_and_results_so_far_stay() {
    // A Python that stops reading after ~3 episodes' worth of requests, then exits.
    let dir = temp_dir("dying");
    let fake = dir.join("python");
    std::fs::write(
        &fake,
        format!(
            "#!/bin/bash\ndd bs=1 count=1400 status=none | \"{}\" \"$@\"\n",
            python().display()
        ),
    )
    .unwrap();
    use std::os::unix::fs::PermissionsExt;
    std::fs::set_permissions(&fake, std::fs::Permissions::from_mode(0o755)).unwrap();
    let out = dir.join("eval.jsonl");
    let r = vbpr()
        .args([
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
        ])
        .arg(&out)
        .env("VBPR_PYTHON", &fake)
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&r.stderr);
    assert_eq!(r.status.code(), Some(1), "{stderr}");
    let errors: Vec<&str> = stderr.lines().filter(|l| l.starts_with("error:")).collect();
    assert_eq!(errors.len(), 1, "{stderr}");
    assert!(
        errors[0].contains("env server for cheetah_run seed") && errors[0].contains("died"),
        "{stderr}"
    );
    let done = vbpr::metrics::read_jsonl(&out).unwrap();
    assert!(
        !done.is_empty() && done.len() < 20,
        "{} episodes kept",
        done.len()
    );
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
