#!/usr/bin/env bash
# The BPR paper's D4RL figure (Figure 1) at the budget a 2-core CPU fits in a session: D4RL's
# recipe on a vbpr SAC run in Gymnasium's HalfCheetah-v5 (200k SAC steps), then on its
# medium-expert set BPR pretraining on state at the paper's 100k updates, TD3+BC on raw state and
# on each frozen BPR encoder (3 seeds, AGENT_STEPS updates, evaluated every 5,000 over 10
# episodes), CQL on raw state and on the BPR encoder of seed 0 at a smoke-test budget (CQL's
# update is ~30x TD3+BC's: 14 GFLOP at batch 256), EDAC (N = 10, eta = 5) on raw state and on
# the BPR encoder of seed 0 at EDAC_STEPS updates (~6 GFLOP per update), and the report
# (Figure 1, the table). Two processes at a time, one thread each.
# Usage: scripts/d4rl_state_cpu.sh [OUT=runs/state] [AGENT_STEPS=60000] [EDAC_STEPS=10000]
# Rerun with larger step counts to extend every run: each resumes its checkpoint.
set -euo pipefail
OUT=${1:-runs/state}
AGENT_STEPS=${2:-60000}
EDAC_STEPS=${3:-10000}
VBPR=${VBPR:-target/release/vbpr}
DATA=$OUT/data
DS=halfcheetah-medium-expert-v5
RUNS=$OUT/$DS
export RAYON_NUM_THREADS=1
[ -f "$OUT/sac-halfcheetah/sac_policy.json" ] || $VBPR behaviour train --algo sac --task HalfCheetah-v5 \
  --config configs/sac-halfcheetah.json --seed 0 --out "$OUT/sac-halfcheetah" --quiet
[ -f "$DATA/halfcheetah_medium_expert-v5.hdf5" ] || $VBPR behaviour d4rl --run "$OUT/sac-halfcheetah" \
  --out "$DATA" --episodes 100 --quiet
common="--obs state --dataset $DS --data-dir $DATA --device cpu --quiet"
job() {  # run one job, resuming its checkpoint: a finished run returns at once, and a larger
         # --steps than it reached extends it (`steps` may change on --resume)
  local dir=$1; shift
  mkdir -p "$dir"
  local resume=""
  [ -d "$dir/checkpoint" ] && resume="--resume"
  echo "== $(date -u +%FT%TZ) vbpr $* $resume" >> "$dir/log.txt"
  "$VBPR" "$@" --out "$dir" $resume >> "$dir/log.txt" 2>&1
}
export -f job; export VBPR
# Phase 1: the pretraining and the raw baselines.
{
  # A finished pretraining (its encoder written) is not run again.
  for s in 0 1 2; do [ -f "$RUNS/bpr-$s/state_encoder.json" ] || echo "$RUNS/bpr-$s pretrain $common --seed $s"; done
  for s in 0 1 2; do echo "$RUNS/td3bc-raw-$s train --algo td3bc --encoder raw --steps $AGENT_STEPS $common --seed $s"; done
} | xargs -P 2 -I{} bash -c 'job {}'
# Phase 2: TD3+BC on each frozen encoder, CQL's smoke runs, EDAC at its smaller budget.
cat > "$OUT/cql-cpu.json" <<'JSON'
{"cql": {"policy_eval_start": 1000}, "eval_every": 1000}
JSON
{
  echo "$RUNS/cql-raw-0 train --algo cql --encoder raw --steps 2000 --config $OUT/cql-cpu.json $common --seed 0"
  echo "$RUNS/cql-bpr-0 train --algo cql --encoder $RUNS/bpr-0 --steps 2000 --config $OUT/cql-cpu.json $common --seed 0"
  echo "$RUNS/edac-bpr-0 train --algo edac --encoder $RUNS/bpr-0 --steps $EDAC_STEPS $common --seed 0"
  for s in 0 1; do echo "$RUNS/td3bc-bpr-$s train --algo td3bc --encoder $RUNS/bpr-$s --steps $AGENT_STEPS $common --seed $s"; done
  echo "$RUNS/edac-raw-0 train --algo edac --encoder raw --steps $EDAC_STEPS $common --seed 0"
  echo "$RUNS/td3bc-bpr-2 train --algo td3bc --encoder $RUNS/bpr-2 --steps $AGENT_STEPS $common --seed 2"
  # Co-training: a fresh encoder trained by BPR in every update, the agent on its features.
  echo "$RUNS/td3bc-cotrain-0 train --algo td3bc --encoder raw --cotrain bpr --steps $AGENT_STEPS $common --seed 0"
} | xargs -P 2 -I{} bash -c 'job {}'
$VBPR report --obs state "$RUNS"
