#!/usr/bin/env python3
"""vbpr beside PyTorch, update by update, in one run on one machine.

For every bench and batch size this runs `vbpr bench` and `scripts/torch_bench.py` (the
PyTorch twins of vbpr's updates) one after the other, each in a fresh process, alternating
which goes first, `--repeats` times, and keeps each side's median. It prints a Markdown table
(updates/s, ratio vbpr / PyTorch, peak RSS) and writes it, with every raw JSON line, to --out.

    python3 scripts/speed_table.py --vbpr target/release/vbpr \\
        --torch-python ~/.cache/vbpr/torch-venv/bin/python --out curves/bench/cpu

Rows (vbpr bench ↔ PyTorch bench):
  bpr                      ↔ bpr
  drqbc_scratch            ↔ drqbc_scratch
  drqbc_frozen_shift       ↔ drqbc_frozen_shift          (frozen BPR encoder under no_grad)
  drqbc_frozen_conv_shift  ↔ drqbc_frozen_shift_release  (release layout: trunks on frozen convs;
                                                          PyTorch backprops into the encoder, as
                                                          the BPR release code does)
  drqbc_cached             ↔ drqbc_cached                (and vs the frozen release run: the
                                                          issue's ≥10× / ≥5× targets)
  drqcql                   ↔ drqcql
  bc                       ↔ bc
  batch                    ↔ batch
  td3bc_state              ↔ td3bc_state                 (TD3+BC on state, the D4RL half's backbone:
                                                          the TD3_BC code's update, halfcheetah shapes)
  bpr_state                ↔ bpr_state                   (BPR on state: the authors' pretraining update)
  cql_state                ↔ cql_state                   (CQL on state: rlkit's CQL(H) + Lagrange update)
  edac_state               ↔ edac_state                  (EDAC on state: N = 10 ensemble, η = 5, the
                                                          diversity term by double backward in PyTorch)
Machines like this one vary ±30% run to run; compare ratios measured side by side.

On a GPU (`--device gpu`, torch on CUDA) `--cpu-batches-too` also times vbpr with batches
assembled on the CPU and uploaded (`vbpr bench --cpu-batches`) beside its default, the
GPU-resident frame store; `--allow-missing-torch` leaves the PyTorch column empty when that
side cannot run (no torch, no CUDA) instead of failing.
"""

import argparse
import json
import os
import statistics
import sys
import time

import cpu_steal

PAIRS = [
    ("bpr", "bpr"),
    ("drqbc_scratch", "drqbc_scratch"),
    ("drqbc_frozen_shift", "drqbc_frozen_shift"),
    ("drqbc_frozen_conv_shift", "drqbc_frozen_shift_release"),
    ("drqbc_cached", "drqbc_cached"),
    ("drqcql", "drqcql"),
    ("bc", "bc"),
    ("batch", "batch"),
    ("td3bc_state", "td3bc_state"),
    ("bpr_state", "bpr_state"),
    ("cql_state", "cql_state"),
    ("edac_state", "edac_state"),
]


def last_json(text, key="bench"):
    for line in reversed(text.splitlines()):
        line = line.strip()
        if line.startswith("{"):
            d = json.loads(line)
            if key in d:
                return d
    raise RuntimeError("no JSON result in output:\n" + text[-2000:])


def run(cmd, env):
    p, steal = cpu_steal.run(cmd, capture_output=True, text=True, env=env)
    if p.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed:\n{p.stderr[-3000:]}")
    d = last_json(p.stdout)
    d["steal"] = steal
    return d


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--vbpr", default="target/release/vbpr")
    ap.add_argument("--torch-python", default=os.path.expanduser("~/.cache/vbpr/torch-venv/bin/python"))
    ap.add_argument("--benches", default=",".join(v for v, _ in PAIRS))
    ap.add_argument("--batch-sizes", default="32,256")
    ap.add_argument("--steps", type=int, default=8)
    ap.add_argument("--warmup", type=int, default=3)
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--device", default="cpu", choices=["cpu", "gpu"])
    ap.add_argument("--out", default=None, help="directory for table.md and raw.jsonl")
    ap.add_argument("--cpu-batches-too", action="store_true",
                    help="also time vbpr with CPU-assembled batches (vbpr bench --cpu-batches)")
    ap.add_argument("--kernels", default=None, choices=["avx512", "avx2", "neon", "portable"],
                    help="force vbpr's CPU kernel path (VBPR_CPU_KERNELS); with avx2, PyTorch is held "
                         "to AVX2 too (ATEN_CPU_CAPABILITY=avx2 for its own kernels, "
                         "ONEDNN_MAX_CPU_ISA=AVX2 for oneDNN, MKL_ENABLE_INSTRUCTIONS=AVX2 for MKL)")
    ap.add_argument("--allow-missing-torch", action="store_true",
                    help="report NaN for PyTorch when its side fails instead of stopping")
    args = ap.parse_args()
    here = os.path.dirname(os.path.abspath(__file__))
    wanted = args.benches.split(",")
    env = dict(os.environ, BURN_DEVICE="flex" if args.device == "cpu" else "wgpu")
    if args.kernels:
        env["VBPR_CPU_KERNELS"] = args.kernels
    # No such cap for `portable`: this PyTorch's GEMM ignores MKL_ENABLE_INSTRUCTIONS=SSE4_2
    # (a 256×256 product on one thread ran at 83.6 GFLOP/s with it, 84.6 without — the AVX-512
    # peak), so a portable row compares vbpr's SSE2 loops with PyTorch's AVX-512 GEMM.
    if args.kernels == "avx2":
        # ATen's own dispatch (get_cpu_capability) ignores the oneDNN and MKL caps: it has its own.
        env.update(ATEN_CPU_CAPABILITY="avx2", ONEDNN_MAX_CPU_ISA="AVX2", MKL_ENABLE_INSTRUCTIONS="AVX2")
    raw, rows, peaks = [], [], []
    for vb, tb in PAIRS:
        if vb not in wanted:
            continue
        for b in [int(x) for x in args.batch_sizes.split(",")]:
            results = {"vbpr": [], "pytorch": [], "vbpr-cpu-batches": []}
            sides = ["vbpr", "pytorch"] + (["vbpr-cpu-batches"] if args.cpu_batches_too else [])
            for r in range(args.repeats):
                order = sides if r % 2 == 0 else sides[::-1]
                for side in order:
                    if side.startswith("vbpr"):
                        cmd = [args.vbpr, "bench", "--benches", vb, "--batch-sizes", str(b),
                               "--steps", str(args.steps), "--warmup", str(args.warmup),
                               "--load-shards", "0", "--devices", args.device]
                        if side == "vbpr-cpu-batches":
                            cmd.append("--cpu-batches")
                    else:
                        cmd = [args.torch_python, os.path.join(here, "torch_bench.py"), "--benches", tb,
                               "--batch-sizes", str(b), "--steps", str(args.steps), "--warmup",
                               str(args.warmup), "--threads", str(args.threads),
                               "--device", "cpu" if args.device == "cpu" else "cuda"]
                    try:
                        d = run(cmd, env)
                    except RuntimeError as e:
                        if side != "pytorch" or not args.allow_missing_torch:
                            raise
                        print(f"PyTorch side failed, left empty: {str(e)[-300:]}", file=sys.stderr)
                        d = {"updates_per_s": float("nan"), "peak_rss_mb": float("nan")}
                    d["side"], d["repeat"] = side, r
                    raw.append(d)
                    results[side].append(d)
                    print(f"{vb:<24} b{b:<4} {side:<8} {d['updates_per_s']:9.3f} upd/s", file=sys.stderr)
            med = {s: statistics.median(x["updates_per_s"] for x in v) if v else float("nan")
                   for s, v in results.items()}
            rss = {s: max((x.get("peak_rss_mb", float("nan")) for x in v), default=float("nan"))
                   for s, v in results.items()}
            flop = next((x.get("gflop_per_update") for x in results["vbpr"]
                         if x.get("gflop_per_update") is not None), None)
            peak = next((x.get("peak_gflops") for x in results["vbpr"]
                         if x.get("peak_gflops") is not None), None)
            gemm_peak = next((x.get("gemm_peak_gflops") for x in results["vbpr"]
                              if x.get("gemm_peak_gflops") is not None), None)
            peaks.append((peak, gemm_peak))
            rows.append((vb, tb, b, med["pytorch"], med["vbpr"], rss["pytorch"], rss["vbpr"],
                         med["vbpr-cpu-batches"], flop, peak))
    vb_lines = [d for d in raw if d.get("side") == "vbpr"]
    pt_lines = [d for d in raw if d.get("side") == "pytorch"]
    kernels = sorted({d.get("kernels", "?") for d in vb_lines})
    cpu = next((d.get("cpu") for d in vb_lines if d.get("cpu")), "?")
    capability = sorted({str(d.get("cpu_capability", "?")) for d in pt_lines})
    caps = sorted({f"oneDNN max ISA {d.get('onednn_max_cpu_isa', '?')}, MKL {d.get('mkl_enable_instructions', '?')}"
                   for d in pt_lines})
    # The measured peak (src/model/cpu_peak.rs: every thread running FMAs at once on vbpr's
    # kernel path); the highest a run measured (a busy moment only lowers it).
    peak = max((p for p, _ in peaks if p), default=None)
    gemm_peak = max((g for _, g in peaks if g), default=None)
    rows = [r[:9] + (peak,) for r in rows]
    lines = [
        f"vbpr vs PyTorch, {args.device}, {os.cpu_count()} cores, {args.threads} torch threads, "
        f"median of {args.repeats} alternating runs, {args.steps} timed updates after {args.warmup}, "
        f"{time.strftime('%Y-%m-%d %H:%M')}",
        "",
        f"CPU: {cpu}; vbpr kernel path: {', '.join(kernels)}; PyTorch CPU capability: "
        f"{', '.join(capability)} ({'; '.join(caps)})" + (f"; measured FP32 peak {peak:.0f} GFLOP/s (an FMA loop on every thread at once)"
                                      if peak else "")
        + (f", vbpr's GEMM on a 1024³ product {gemm_peak:.0f} GFLOP/s" if gemm_peak else "")
        + ". % of peak counts only GEMM FLOPs (vbpr's count; PyTorch's update does the same products)",
        "",
        cpu_steal.summary([d.get("steal") for d in raw]),
        "",
        "| update (vbpr ↔ PyTorch) | batch | PyTorch upd/s | vbpr upd/s | vbpr / PyTorch | GFLOP/update | vbpr % of peak | PyTorch % of peak | PyTorch peak RSS MB | vbpr peak RSS MB |"
        + (" vbpr upd/s, CPU-assembled batches |" if args.cpu_batches_too else ""),
        "|---|---|---|---|---|---|---|---|---|---|" + ("---|" if args.cpu_batches_too else ""),
    ]
    for vb, tb, b, pt, vp, prss, vrss, vcpu, flop, pk in rows:
        name = vb if vb == tb else f"{vb} ↔ {tb}"
        extra = f" {vcpu:.3f} |" if args.cpu_batches_too else ""
        fl = f"{flop:.3f}" if flop else "–"
        pc = f"{100 * flop * vp / pk:.0f}%" if flop and pk else "–"
        # Only a twin running the same products (same name) is put against the same count.
        ppc = f"{100 * flop * pt / pk:.0f}%" if flop and pk and vb == tb else "–"
        lines.append(f"| {name} | {b} | {pt:.3f} | {vp:.3f} | {vp / pt:.2f} | {fl} | {pc} | {ppc} | {prss:.0f} | {vrss:.0f} |{extra}")
    cached = {r[2]: r[4] for r in rows if r[0] == "drqbc_cached"}
    release = {r[2]: r[3] for r in rows if r[0] == "drqbc_frozen_conv_shift"}
    for b in sorted(set(cached) & set(release)):
        lines.append("")
        lines.append(f"cached DrQ+BC at batch {b}: {cached[b] / release[b]:.1f}× the PyTorch frozen (release) run")
    table = "\n".join(lines) + "\n"
    print(table)
    if args.out:
        os.makedirs(args.out, exist_ok=True)
        with open(os.path.join(args.out, "table.md"), "w") as f:
            f.write(table)
        with open(os.path.join(args.out, "raw.jsonl"), "w") as f:
            for d in raw:
                f.write(json.dumps(d) + "\n")


if __name__ == "__main__":
    main()
