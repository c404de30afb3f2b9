#!/usr/bin/env bash
# Does the pipeline learn? On a cheetah_run medium_expert dataset generated from an ARS
# behaviour run: BPR pretraining, then DrQ+BC on the frozen encoder, evaluated for 10 full
# episodes, beside the behaviour policy's and a random policy's returns.
# Sized for a 2-core CPU (about half an hour); scale the numbers up on a GPU machine.
# Usage: scripts/learning_check.sh BEHAVIOUR_RUN OUT_DIR
set -euo pipefail
RUN=${1:?behaviour run directory (vbpr behaviour train --out)}
OUT=${2:?output directory}
VBPR=${VBPR:-vbpr}
EPISODES=${EPISODES:-20}
BPR_STEPS=${BPR_STEPS:-1000}
AGENT_STEPS=${AGENT_STEPS:-5000}

$VBPR collect --task cheetah_run --policy "$RUN" --level medium_expert --noise 0.1 \
  --episodes "$EPISODES" --workers 2 --out "$OUT/data" --quiet
$VBPR pretrain --dataset cheetah_run_medium_expert --data-dir "$OUT/data" \
  --steps "$BPR_STEPS" --batch-size 32 --device auto --out "$OUT/bpr-0" --quiet
$VBPR train --algo drqbc --dataset cheetah_run_medium_expert --data-dir "$OUT/data" \
  --encoder "$OUT/bpr-0" --no-augment --steps "$AGENT_STEPS" --eval-every "$AGENT_STEPS" \
  --eval-episodes 10 --eval-workers 2 --device auto --out "$OUT/drqbc-bpr-0" --quiet
$VBPR eval --task cheetah_run --policy random --episodes 10 --workers 2 --out "$OUT/random.jsonl" --quiet
cat "$OUT/data/main/cheetah_run/medium_expert/84px/dataset_card.json"
