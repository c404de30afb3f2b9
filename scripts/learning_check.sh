#!/usr/bin/env bash
# Does the pipeline learn? On a medium_expert dataset of TASK (default cheetah_run) generated
# from a behaviour run (`vbpr behaviour train`): BPR pretraining then DrQ+BC on the frozen
# encoder, and DrQ+BC from scratch under the same budget (updates × batch), each evaluated for
# 10 full episodes, beside the behaviour policy's and a random policy's returns. Prints a
# Markdown table at the end.
# The defaults fit a 2-core CPU (about an hour); scale them up on a GPU machine.
# Usage: scripts/learning_check.sh BEHAVIOUR_RUN OUT_DIR
set -euo pipefail
RUN=${1:?behaviour run directory (vbpr behaviour train --out)}
OUT=${2:?output directory}
VBPR=${VBPR:-vbpr}
TASK=${TASK:-cheetah_run}
EPISODES=${EPISODES:-20}
BPR_STEPS=${BPR_STEPS:-1000}
AGENT_STEPS=${AGENT_STEPS:-2000}
BATCH=${BATCH:-32}
DEVICE=${DEVICE:-auto}
DATASET=${TASK}_medium_expert

[ -f "$OUT/data/main/$TASK/medium_expert/84px/dataset_card.json" ] ||
  $VBPR collect --task "$TASK" --policy "$RUN" --level medium_expert --noise 0.1 \
    --episodes "$EPISODES" --workers 2 --out "$OUT/data" --quiet
$VBPR pretrain --dataset "$DATASET" --data-dir "$OUT/data" \
  --steps "$BPR_STEPS" --batch-size "$BATCH" --device "$DEVICE" --out "$OUT/bpr-0" --quiet --resume
$VBPR train --algo drqbc --dataset "$DATASET" --data-dir "$OUT/data" \
  --encoder "$OUT/bpr-0" --no-augment --steps "$AGENT_STEPS" --batch-size "$BATCH" \
  --eval-every "$AGENT_STEPS" --eval-episodes 10 --eval-workers 2 --device "$DEVICE" \
  --out "$OUT/drqbc-bpr-0" --quiet --resume
$VBPR train --algo drqbc --dataset "$DATASET" --data-dir "$OUT/data" \
  --encoder scratch --steps "$AGENT_STEPS" --batch-size "$BATCH" \
  --eval-every "$AGENT_STEPS" --eval-episodes 10 --eval-workers 2 --device "$DEVICE" \
  --out "$OUT/drqbc-scratch-0" --quiet --resume
[ -f "$OUT/random.jsonl" ] ||
  $VBPR eval --task "$TASK" --policy random --episodes 10 --workers 2 --out "$OUT/random.jsonl" --quiet
python3 "$(dirname "$0")/learning_table.py" "$OUT" "$TASK" | tee "$OUT/learning_check.md"
