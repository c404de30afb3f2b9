#!/usr/bin/env bash
# The BPR paper's Figure 4 at CPU scale (issue: representation objectives): every objective
# pretrains the same encoder for the same number of updates on the same data, then DrQ+BC trains
# on each frozen encoder (and, for co-training, on a fresh encoder trained by the BPR loss in the
# same update); 2 seeds, 5 evaluation episodes on clean cheetah_run. The sweep runs one job at a
# time, so the pretraining seconds it reports are comparable (same machine, one after another).
# Data: the demo's clean cheetah_run medium_expert set (ARS behaviour policy, 8 episodes of 500
# steps), made by `vbpr demo` if it is not there yet. Budgets: configs/sweep-objectives-cpu.json
# (300 pretraining updates, 1500 agent updates, batch 32) — about an hour on 2 cores.
# Usage: scripts/objectives_cpu.sh [OUT=runs/objectives]
set -euo pipefail
OUT=${1:-runs/objectives}
VBPR=${VBPR:-target/release/vbpr}
[ -f runs/demo/data/main/cheetah_run/medium_expert/84px/dataset_card.json ] || $VBPR demo --out runs/demo
$VBPR sweep --config configs/sweep-objectives-cpu.json --out "$OUT/sweep" --jobs 1 --quiet
$VBPR report "$OUT/sweep" --format md
