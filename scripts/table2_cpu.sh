#!/usr/bin/env bash
# The seed paper's Table-2 direction at CPU scale (issue: comparability, part 6): a distracted
# cheetah_run medium_expert dataset made the way V-D4RL made its distracted sets (a behaviour
# policy's medium and expert rollouts rendered under train:easy, colour + camera + background),
# then DrQ+BC from scratch vs BPR + DrQ+BC (paper layout), 3 seeds, each evaluated for 10 full
# episodes on none / train:easy / test:easy, and vbpr report's Table 2 with figures.
# Backgrounds: the synthetic DAVIS-layout folder of tests/golden/make_backgrounds.py (DAVIS 2017 is
# not downloadable here); pass a real DAVIS folder as BACKGROUNDS to use the real videos.
# Budgets (configs/sweep-table2-cpu.json): 1k BPR updates and 2k agent updates at batch 32 —
# about an hour on a 2-core CPU. Usage: scripts/table2_cpu.sh [OUT=runs/table2]
set -euo pipefail
OUT=${1:-runs/table2}
VBPR=${VBPR:-target/release/vbpr}
PY=${VBPR_PYTHON:-$HOME/.cache/vbpr/venv/bin/python}
BACKGROUNDS=${BACKGROUNDS:-$OUT/backgrounds}
EPISODES=${EPISODES:-20}
[ "$OUT" = runs/table2 ] || { echo "configs/sweep-table2-cpu.json expects OUT=runs/table2" >&2; exit 2; }
[ -d "$BACKGROUNDS/JPEGImages" ] || "$PY" tests/golden/make_backgrounds.py "$BACKGROUNDS" --frames 2
[ -f "$OUT/behaviour/ars_policy.json" ] ||
  $VBPR behaviour train --task cheetah_run --budget 60 --out "$OUT/behaviour" --quiet
[ -f "$OUT/data/distracting/cheetah_medium_expert/84px/easy/dataset_card.json" ] ||
  $VBPR collect --task cheetah_run --policy "$OUT/behaviour" --level medium_expert --noise 0.1 \
    --distraction train:easy --backgrounds "$BACKGROUNDS" --episodes "$EPISODES" --workers 2 \
    --out "$OUT/data" --quiet
$VBPR sweep --config configs/sweep-table2-cpu.json --out "$OUT/sweep" --quiet
$VBPR report "$OUT/sweep" --format md
