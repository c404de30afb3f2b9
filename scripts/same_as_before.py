#!/usr/bin/env python3
"""Does a restructured binary run every long loop exactly as the one before it?

Usage: scripts/same_as_before.py OLD_VBPR NEW_VBPR WORK_DIR

On small built-in inputs (the synthetic pixel dataset, a random D4RL-layout state file,
cheetah_run in dm_control), for each loop — pixel pretraining, DrQ+BC on the pretrained encoder,
state TD3+BC, state BPR pretraining, SAC, ARS — it runs:
  1. OLD and NEW from scratch: their result lines (times dropped) and checkpoint files must be
     equal byte for byte (state.json without its wall time, the networks with burn's random
     parameter ids zeroed; the manifest and the optimizer records aside, see below);
  2. OLD for half the budget, then NEW resuming that checkpoint for the whole budget: the lines
     must equal NEW's uninterrupted run's (an old checkpoint still resumes).
Prints one line per loop and check; exits 1 on any difference.
"""
import hashlib
import json
import os
import subprocess
import sys
from pathlib import Path

# What differs between two runs of one binary: times, and the run folder a line names.
IGNORED = {"wall_s", "elapsed_s", "updates_per_s", "seconds", "train_s", "eval_s", "time",
           "policy"}


def lines(path):
    out = []
    if not path.exists():
        return out
    for line in path.read_text().splitlines():
        d = json.loads(line)
        out.append({k: v for k, v in d.items() if k not in IGNORED})
    return out


def without_param_ids(data):
    """A burn record with its parameter ids zeroed: burn draws them at random for every module
    it builds (`param_id`, a CBOR u64), so two runs of one binary differ there and nowhere else."""
    key = b"hparam_id\x1b"
    out, at = bytearray(data), 0
    while (at := data.find(key, at)) >= 0:
        out[at + len(key):at + len(key) + 8] = bytes(8)
        at += len(key) + 8
    return bytes(out)


def checkpoint_files(run):
    files = {}
    ck = run / "checkpoint"
    if not ck.is_dir():
        return files
    for f in sorted(ck.rglob("*")):
        # The manifest hashes state.json, wall time included. Optimizer records are keyed by
        # burn's random parameter ids in hash-map order, so their bytes differ between two runs
        # of one binary: check 2 (a resume continues loss for loss only with Adam's state as
        # it was) is what shows they are the same.
        if not f.is_file() or f.name == "manifest.json" or f.name.endswith("_optim.bpk"):
            continue
        if f.name == "state.json":
            d = json.loads(f.read_text())
            d.pop("wall_s", None)
            files[f.name] = json.dumps(d, sort_keys=True)
        else:
            data = f.read_bytes()
            if f.suffix == ".bpk":
                data = without_param_ids(data)
            files[str(f.relative_to(ck))] = hashlib.sha256(data).hexdigest()
    return files


def run(binary, args, out, extra=()):
    cmd = [binary, *args, "--out", str(out), *extra]
    r = subprocess.run(cmd, capture_output=True, text=True)
    if r.returncode != 0:
        sys.exit(f"{' '.join(cmd)} failed ({r.returncode}):\n{r.stderr[-2000:]}")
    return r.stderr


def main():
    old, new, work = sys.argv[1], sys.argv[2], Path(sys.argv[3])
    work.mkdir(parents=True, exist_ok=True)
    pix = work / "pixels"
    if not pix.exists():
        subprocess.run([new, "synth", "--out", str(pix)], check=True, capture_output=True)
    state_data = work / "state-data"
    if not (state_data / "halfcheetah_medium-v5.hdf5").exists():
        state_data.mkdir(exist_ok=True)
        # A small D4RL-layout file written by h5py (the test venv's).
        py = os.environ.get("VBPR_PYTHON", os.path.expanduser("~/.cache/vbpr/venv/bin/python"))
        subprocess.run([py, "-c", f"""
import h5py, numpy as np
rng = np.random.default_rng(0)
n, d, a = 600, 17, 6
with h5py.File('{state_data}/halfcheetah_medium-v5.hdf5', 'w') as f:
    f['observations'] = rng.normal(size=(n, d)).astype('f4')
    f['next_observations'] = rng.normal(size=(n, d)).astype('f4')
    f['actions'] = np.tanh(rng.normal(size=(n, a))).astype('f4')
    f['rewards'] = rng.normal(size=n).astype('f4')
    f['terminals'] = np.zeros(n, bool)
    t = np.zeros(n, bool); t[199::200] = True
    f['timeouts'] = t
"""], check=True)
    cfgs = work / "configs"
    cfgs.mkdir(exist_ok=True)

    def cfg(name, body):
        p = cfgs / name
        p.write_text(json.dumps(body))
        return str(p)

    pre_cfg = cfg("pretrain.json", {"batch_size": 4, "zeta_batch": 8, "zeta_every": 4,
                                    "log_every": 2, "checkpoint_every": 4})
    agent_cfg = cfg("agent.json", {"batch_size": 4, "zeta_batch": 8, "zeta_every": 4,
                                   "log_every": 2, "checkpoint_every": 4, "eval_every": 8,
                                   "eval_episodes": 1, "eval_max_steps": 10})
    state_cfg = cfg("agent-state.json", {"batch_size": 16, "log_every": 10, "eval_every": 20,
                                         "eval_episodes": 1})
    state_pre_cfg = cfg("pretrain-state.json", {"batch_size": 16, "log_every": 10})
    sac_cfg = cfg("sac.json", {"seed_steps": 20, "batch_size": 16, "hidden_dim": 32,
                               "episode_steps": 20, "eval_every": 40, "eval_episodes": 1,
                               "workers": 1})
    ars_cfg = cfg("ars.json", {"directions": 2, "top": 1, "episode_steps": 20, "eval_every": 2,
                               "eval_episodes": 1, "workers": 1})
    encoder = work / "old" / "pretrain"
    state_enc = work / "old" / "pretrain-state"
    loops = [
        # (name, args without --out, budget flag, budget, result files)
        ("pixel pretraining", ["pretrain", "--dataset", str(pix), "--config", pre_cfg,
                               "--device", "cpu", "--quiet"], "--steps", 8, ["metrics.jsonl"]),
        ("DrQ+BC on a frozen encoder", ["train", "--algo", "drqbc", "--dataset", str(pix),
                                        "--task", "cheetah_run", "--encoder", str(encoder),
                                        "--config", agent_cfg, "--device", "cpu", "--quiet"],
         "--steps", 16, ["metrics.jsonl", "eval.jsonl"]),
        ("state BPR pretraining", ["pretrain", "--obs", "state", "--dataset",
                                   "halfcheetah-medium-v5", "--data-dir", str(state_data),
                                   "--for", "td3bc", "--config", state_pre_cfg, "--device", "cpu",
                                   "--quiet"],
         "--steps", 40, ["metrics.jsonl"]),
        ("state TD3+BC on BPR", ["train", "--obs", "state", "--algo", "td3bc", "--dataset",
                                 "halfcheetah-medium-v5", "--data-dir", str(state_data),
                                 "--encoder", str(state_enc), "--config", state_cfg,
                                 "--eval-workers", "1", "--device", "cpu", "--quiet"],
         "--steps", 40, ["metrics.jsonl", "eval.jsonl"]),
        ("SAC", ["behaviour", "train", "--algo", "sac", "--task", "cheetah_run", "--config",
                 sac_cfg, "--device", "cpu", "--quiet"], "--budget", 80,
         ["returns.jsonl", "metrics.jsonl"]),
        ("ARS", ["behaviour", "train", "--task", "cheetah_run", "--config", ars_cfg, "--quiet"],
         "--budget", 4, ["returns.jsonl"]),
    ]
    failed = False
    for name, args, flag, budget, files in loops:
        slug = name.split()[0].lower() + "-" + name.split()[-1].lower()
        if name == "pixel pretraining":
            a, b = encoder, work / "new" / "pretrain"
        elif name == "state BPR pretraining":
            a, b = state_enc, work / "new" / "pretrain-state"
        else:
            a, b = work / "old" / slug, work / "new" / slug
        half, resumed = work / "half" / slug, None
        for d in (a, b, half):
            if d.exists():
                subprocess.run(["rm", "-rf", str(d)], check=True)
        run(old, args, a, [flag, str(budget)])
        run(new, args, b, [flag, str(budget)])
        same_lines = all(lines(a / f) == lines(b / f) for f in files)
        same_ck = checkpoint_files(a) == checkpoint_files(b)
        run(old, args, half, [flag, str(budget // 2)])
        said = run(new, args, half, [flag, str(budget), "--resume", "--force"])
        resumed = all(lines(half / f) == lines(b / f) for f in files) and "resuming at" in said
        for check, ok in [("fresh run: same lines", same_lines),
                          ("fresh run: same checkpoint files", same_ck),
                          ("old checkpoint resumed: same lines", resumed)]:
            print(f"{name:28} {check:38} {'same' if ok else 'DIFFERENT'}")
            failed |= not ok
    sys.exit(1 if failed else 0)


if __name__ == "__main__":
    main()
