"""Summarise scripts/learning_check.sh's runs as a Markdown table (stdlib only).

Usage: python3 scripts/learning_table.py OUT_DIR TASK
Rows: DrQ+BC on the frozen BPR encoder, DrQ+BC from scratch, a uniform-random policy and the
behaviour data itself (the dataset card's return, i.e. the behaviour policies with their noise).
"""
import json
import math
import sys
from pathlib import Path


def returns(path):
    """Episode returns of the last evaluated update in an eval.jsonl (clean episodes only)."""
    lines = [json.loads(l) for l in Path(path).read_text().splitlines() if l.strip()]
    lines = [l for l in lines if l.get("mode", "none") == "none"]
    last = max((l.get("update", 0) for l in lines), default=0)
    return [l["return"] for l in lines if l.get("update", 0) == last]


def mean_std(x):
    m = sum(x) / len(x)
    return m, math.sqrt(sum((v - m) ** 2 for v in x) / len(x))


def main():
    out, task = Path(sys.argv[1]), sys.argv[2]
    card = json.loads((out / f"data/main/{task}/medium_expert/84px/dataset_card.json").read_text())
    behaviour = card["return_mean"]
    rows = []
    for name, path in [
        ("DrQ+BC, frozen BPR encoder", out / "drqbc-bpr-0/eval.jsonl"),
        ("DrQ+BC from scratch", out / "drqbc-scratch-0/eval.jsonl"),
        ("random policy", out / "random.jsonl"),
    ]:
        if path.exists():
            r = returns(path)
            rows.append((name, *mean_std(r), len(r)))
    print(f"| method ({task}, medium_expert, {card['episodes']} episodes) | return | vs behaviour |")
    print("|---|---|---|")
    for name, m, s, n in rows:
        print(f"| {name} | {m:.1f} ± {s:.1f} ({n} ep.) | {100 * m / behaviour:.0f}% |")
    print(f"| behaviour data (noise {card['noise']}) | {behaviour:.1f} ± {card['return_std']:.1f} "
          f"({card['episodes']} ep.) | 100% |")


if __name__ == "__main__":
    main()
