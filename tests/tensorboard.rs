//! TensorBoard event files beside every run's JSONL, read back by the real `tensorboard`
//! package (its `EventAccumulator`, what `tensorboard --logdir` loads): every scalar of
//! `metrics.jsonl`, `eval.jsonl` and `returns.jsonl` at its step, in state pretraining, state
//! training (stopped and resumed: the event file then mirrors the JSONL the resume kept), pixel
//! pretraining, pixel agent training (with its evaluations), SAC and ARS; `--no-tensorboard`
//! writes none.

mod common;

use common::*;
use std::path::Path;

/// For each run folder: every (tag, step, value) of its JSONL files equals what TensorBoard's
/// reader gives for that folder, as f32 (event files hold float32 values), and the count of
/// values per tag is the same (nothing extra, nothing missing).
const CHECK: &str = r#"
import json, math, os, sys
from collections import defaultdict
from tensorboard.backend.event_processing import event_accumulator

STEP_KEYS = ["update", "step", "iteration"]

def expected(run):
    want = defaultdict(list)
    for name in ["metrics.jsonl", "eval.jsonl", "returns.jsonl"]:
        path = os.path.join(run, name)
        if not os.path.exists(path):
            continue
        stem = name[:-len(".jsonl")]
        for text in open(path):
            line = json.loads(text)
            key = next((k for k in STEP_KEYS if isinstance(line.get(k), int)), None)
            if key is None:
                continue
            for k, v in line.items():
                if k == key or isinstance(v, bool) or not isinstance(v, (int, float)):
                    continue
                parts = ([] if stem == "metrics" else [stem])
                if isinstance(line.get("distraction"), str):
                    parts.append(line["distraction"])
                want["/".join(parts + [k])].append((line[key], v))
    return want

out = {}
for run in sys.argv[1:]:
    acc = event_accumulator.EventAccumulator(run, size_guidance={"scalars": 0})
    acc.Reload()
    want = expected(run)
    got_tags = sorted(acc.Tags()["scalars"])
    assert got_tags == sorted(want), (run, got_tags, sorted(want))
    n = 0
    for tag, pairs in want.items():
        got = sorted((e.step, e.value) for e in acc.Scalars(tag))
        exp = sorted((s, float(__import__("numpy").float32(v))) for s, v in pairs)
        assert len(got) == len(exp), (run, tag, len(got), len(exp))
        for (gs, gv), (es, ev) in zip(got, exp):
            assert gs == es and (gv == ev or (math.isnan(gv) and math.isnan(ev))), (run, tag, gs, gv, es, ev)
        n += len(got)
    out[run] = dict(tags=len(want), values=n, names=got_tags)
print(json.dumps(out))
"#;

fn event_files(dir: &Path) -> Vec<String> {
    std::fs::read_dir(dir)
        .unwrap()
        .filter_map(|e| e.ok())
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .filter(|n| n.starts_with("events.out.tfevents."))
        .collect()
}

#[test]
fn tensorboard_reads_every_runs_scalars_as_the_jsonl_has_them() {
    let dir = temp_dir("tensorboard");
    let data = dir.join("data");
    write_state_dataset(&data.join("halfcheetah_medium-v5.hdf5"), 300);
    let state = |args: &[&str], out: &Path| state_run(args, &data, out);
    let bpr = dir.join("bpr");
    run_ok(&mut state(
        &["pretrain", "--steps", "300", "--batch-size", "32"],
        &bpr,
    ));
    // A run whose second checkpoint (at 1200) fails, as on a full disk, after it logged 800,
    // 1000 and 1200 and evaluated at 1200: the resume from 600 drops those lines from the JSONL
    // and writes them again, and the event file must follow (not hold them twice).
    let agent = dir.join("agent.json");
    std::fs::write(
        &agent,
        r#"{"batch_size": 32, "log_every": 200, "eval_every": 600, "eval_episodes": 1}"#,
    )
    .unwrap();
    let td3bc = dir.join("td3bc");
    let train = |steps: &str| {
        let mut c = state(&["train", "--algo", "td3bc", "--steps", steps], &td3bc);
        c.arg("--config").arg(&agent).arg("--encoder").arg(&bpr);
        c
    };
    let failed = train("1200")
        .env("VBPR_FAIL_CHECKPOINT_AFTER", "1")
        .output()
        .unwrap();
    assert_eq!(failed.status.code(), Some(1));
    assert!(read_text(&td3bc.join("metrics.jsonl")).contains("\"step\":1200"));
    run_ok(train("1200").arg("--resume"));
    assert_eq!(
        event_files(&td3bc).len(),
        2,
        "one per JSONL: {:?}",
        event_files(&td3bc)
    );
    let pixels = dir.join("pixels");
    let synth = synth_pixel_dataset(&dir.join("pixel-data"));
    let cfg = dir.join("pretrain.json");
    std::fs::write(
        &cfg,
        r#"{"batch_size": 4, "zeta_batch": 8, "zeta_every": 2, "log_every": 1}"#,
    )
    .unwrap();
    run_ok(
        vbpr()
            .arg("pretrain")
            .arg("--dataset")
            .arg(&synth)
            .arg("--config")
            .arg(&cfg)
            .args(["--device", "cpu", "--quiet", "--steps", "4", "--out"])
            .arg(&pixels),
    );
    let sac = dir.join("sac");
    let sac_cfg = dir.join("sac.json");
    std::fs::write(
        &sac_cfg,
        r#"{"steps": 120, "seed_steps": 40, "batch_size": 16, "hidden_dim": 16, "hidden_layers": 2,
            "episode_steps": 30, "eval_every": 60, "eval_episodes": 1, "workers": 1}"#,
    )
    .unwrap();
    run_ok(
        vbpr()
            .args([
                "behaviour",
                "train",
                "--algo",
                "sac",
                "--task",
                "HalfCheetah-v5",
            ])
            .arg("--config")
            .arg(&sac_cfg)
            .args(["--device", "cpu", "--out"])
            .arg(&sac),
    );
    // Pixel agent training (its metrics, and eval.jsonl's episodes per eval mode) and ARS.
    let agent_run = dir.join("drqbc");
    let agent_cfg = dir.join("drqbc.json");
    std::fs::write(
        &agent_cfg,
        r#"{"batch_size": 4, "zeta_batch": 8, "zeta_every": 2, "log_every": 1, "eval_every": 2,
            "eval_episodes": 1, "eval_max_steps": 10}"#,
    )
    .unwrap();
    run_ok(
        vbpr()
            .args([
                "train",
                "--algo",
                "drqbc",
                "--task",
                "cheetah_run",
                "--encoder",
                "scratch",
            ])
            .arg("--dataset")
            .arg(&synth)
            .arg("--config")
            .arg(&agent_cfg)
            .args(["--device", "cpu", "--quiet", "--steps", "4", "--out"])
            .arg(&agent_run),
    );
    let ars = dir.join("ars");
    let ars_cfg = dir.join("ars.json");
    std::fs::write(
        &ars_cfg,
        r#"{"directions": 2, "top": 1, "episode_steps": 10, "eval_every": 1, "eval_episodes": 1, "workers": 1}"#,
    )
    .unwrap();
    run_ok(
        vbpr()
            .args([
                "behaviour",
                "train",
                "--task",
                "cheetah_run",
                "--budget",
                "2",
                "--quiet",
            ])
            .arg("--config")
            .arg(&ars_cfg)
            .arg("--out")
            .arg(&ars),
    );
    let runs = [&bpr, &td3bc, &pixels, &sac, &agent_run, &ars];
    let out = std::process::Command::new(python())
        .args(["-c", CHECK])
        .args(runs)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let counts: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    for run in runs {
        let c = &counts[run.to_str().unwrap()];
        assert!(c["values"].as_u64().unwrap() > 0, "{run:?}: {c}");
    }
    // What TensorBoard lists (read from the event files): the evaluations as return and
    // normalised score per step, a pixel agent's per eval mode, ARS's per iteration.
    let names = |run: &Path| -> Vec<String> {
        counts[run.to_str().unwrap()]["names"]
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v.as_str().unwrap().to_string())
            .collect()
    };
    for (run, tag) in [
        (&td3bc, "eval/normalized_score"),
        (&td3bc, "critic_loss"),
        (&agent_run, "eval/none/return"),
        (&agent_run, "actor_loss"),
        (&ars, "returns/eval_return"),
        (&sac, "returns/eval_return"),
    ] {
        assert!(
            names(run).iter().any(|n| n == tag),
            "{run:?}: no {tag} in {:?}",
            names(run)
        );
    }

    // --no-tensorboard: no event file.
    let quiet = dir.join("no-tb");
    run_ok(&mut state(
        &["pretrain", "--steps", "20", "--no-tensorboard"],
        &quiet,
    ));
    assert!(quiet.join("metrics.jsonl").is_file());
    assert!(event_files(&quiet).is_empty(), "{:?}", event_files(&quiet));
    // $VBPR_NO_TENSORBOARD=1 (what a sweep passes its runs): the same.
    let quiet_env = dir.join("no-tb-env");
    run_ok(state(&["pretrain", "--steps", "20"], &quiet_env).env("VBPR_NO_TENSORBOARD", "1"));
    assert!(quiet_env.join("metrics.jsonl").is_file());
    assert!(
        event_files(&quiet_env).is_empty(),
        "{:?}",
        event_files(&quiet_env)
    );
}
