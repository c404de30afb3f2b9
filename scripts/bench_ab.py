#!/usr/bin/env python3
"""Before/after timing of two vbpr binaries: `vbpr bench` of each in fresh processes, in pairs
run back to back (A B, then B A, ...: so that a shift in the host's load hits both sides alike),
the median updates/s per (bench, batch) and B/A, and the median and range of the pairs' own B/A
— the figure to read on a host whose speed moves between phases minutes apart (a VM whose
second vCPU is sometimes shared): each pair runs within one phase. Every run's JSON line goes to
--out (JSONL), tagged with the side, its binary and its pair.

    python3 scripts/bench_ab.py --a /tmp/vbpr-before --b target/release/vbpr \
        --benches cql_state,td3bc_state --batch-sizes 32,256 --repeats 4 --out ab.jsonl
"""
import argparse
import json
import statistics
import sys

import cpu_steal


def run(binary, args):
    cmd = [binary, "bench", "--benches", args.benches, "--batch-sizes", args.batch_sizes,
           "--warmup", str(args.warmup), "--steps", str(args.steps), "--load-shards", "0"]
    out, steal = cpu_steal.run(cmd, capture_output=True, text=True)
    if out.returncode != 0:
        sys.exit(f"{binary}: vbpr bench failed: {out.stderr.strip().splitlines()[-1:]}")
    lines = [json.loads(l) for l in out.stdout.splitlines() if l.startswith("{")]
    for line in lines:
        line["steal"] = steal
    return lines


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--a", required=True, help="the 'before' binary")
    ap.add_argument("--b", required=True, help="the 'after' binary")
    ap.add_argument("--benches", required=True)
    ap.add_argument("--batch-sizes", default="32,256")
    ap.add_argument("--warmup", type=int, default=5)
    ap.add_argument("--steps", type=int, default=30)
    ap.add_argument("--repeats", type=int, default=4)
    ap.add_argument("--out", help="JSONL of every run")
    args = ap.parse_args()
    rows = []
    for r in range(args.repeats):
        order = (("a", args.a), ("b", args.b))
        for side, binary in order if r % 2 == 0 else order[::-1]:
            for line in run(binary, args):
                line.update(side=side, binary=binary, repeat=r)
                rows.append(line)
    if args.out:
        with open(args.out, "w") as f:
            for line in rows:
                f.write(json.dumps(line) + "\n")
    keys = sorted({(l["bench"], l["batch_size"]) for l in rows})
    cpu = rows[0].get("cpu", "?")
    kernels = rows[0].get("kernels", "?")
    print(f"CPU: {cpu}; kernel path: {kernels}; median of {args.repeats} alternating runs, "
          f"{args.steps} timed updates after {args.warmup}")
    print("| bench | batch | A upd/s | B upd/s | B / A | pairs' B / A: median [range] | A runs | B runs |")
    print("|---|---|---|---|---|---|---|---|")
    for bench, batch in keys:
        side = lambda s: [l["updates_per_s"] for l in rows
                          if l["side"] == s and l["bench"] == bench and l["batch_size"] == batch]
        a, b = side("a"), side("b")
        ma, mb = statistics.median(a), statistics.median(b)
        pairs = [y / x for x, y in zip(a, b)]
        fmt = lambda v: " ".join(f"{x:.2f}" for x in v)
        spread = f"{statistics.median(pairs):.3f} [{min(pairs):.2f}–{max(pairs):.2f}]"
        print(f"| {bench} | {batch} | {ma:.3f} | {mb:.3f} | {mb / ma:.2f} | {spread} | {fmt(a)} | {fmt(b)} |")
    print("\n" + cpu_steal.summary([l["steal"] for l in rows]))


if __name__ == "__main__":
    main()
