#!/usr/bin/env bash
# The BPR paper's D4RL figure (Figure 1) at the budget a 2-core CPU fits in a session: D4RL's
# recipe on a vbpr SAC run in a Gymnasium MuJoCo env (200k SAC steps, configs/sac-<env>.json),
# then on one of its sets (DATASET, medium-expert by default) BPR pretraining on state at the
# paper's 100k updates, TD3+BC on raw state and on each frozen BPR encoder (SEEDS, AGENT_STEPS
# updates, evaluated every 5,000 over 10 episodes) and, with the default BACKBONES, CQL on raw state and on the BPR encoder of
# the first seed at a smoke-test budget (CQL's update is ~30x TD3+BC's: 14 GFLOP at batch 256),
# EDAC (N = 10, eta = 5) on raw state and on that encoder at EDAC_STEPS updates (~6 GFLOP per
# update) and one co-training run; then the report (Figure 1, the table). Two processes at a
# time, one thread each.
# Usage: [TASK=HalfCheetah-v5] [SEEDS="0 1 2"] [BACKBONES="td3bc cql edac cotrain"] \
#        [EXPERT=final|best] [DATASET=medium-expert|expert|medium|medium-replay] \
#        scripts/d4rl_state_cpu.sh [OUT=runs/state] [AGENT_STEPS=60000] [EDAC_STEPS=10000]
# Rerun with larger step counts to extend every run: each resumes its checkpoint.
# (It made curves/d4rl-state-cpu. Grids of runs on data already generated are `vbpr sweep`'s:
# configs/sweep-d4rl-state-cpu.json is this script's Figure-1 grid.)
set -euo pipefail
OUT=${1:-runs/state}
AGENT_STEPS=${2:-60000}
EDAC_STEPS=${3:-10000}
VBPR=${VBPR:-target/release/vbpr}
TASK=${TASK:-HalfCheetah-v5}
SEEDS=${SEEDS:-0 1 2}
BACKBONES=${BACKBONES:-td3bc cql edac cotrain}
EXPERT=${EXPERT:-final}   # the expert policy: SAC's final one, or its best evaluated checkpoint
DATASET=${DATASET:-medium-expert}   # which of the four generated sets the runs train on
ENV=$(echo "${TASK%-v5}" | tr '[:upper:]' '[:lower:]')   # HalfCheetah-v5 -> halfcheetah
FIRST=${SEEDS%% *}
DATA=$OUT/data
DS=$ENV-$DATASET-v5
RUNS=$OUT/$DS
export RAYON_NUM_THREADS=1
# SAC writes sac_policy.json at every evaluation, so its presence does not mean the run ended:
# resume the checkpoint whenever there is one (a finished run returns at once).
sac_resume=""
[ -d "$OUT/sac-$ENV/checkpoint" ] && sac_resume="--resume"
$VBPR behaviour train --algo sac --task "$TASK" --config "configs/sac-$ENV.json" --seed 0 \
  --out "$OUT/sac-$ENV" --quiet $sac_resume
# `behaviour d4rl` writes all four sets at once.
[ -f "$DATA/${ENV}_medium_expert-v5.hdf5" ] || $VBPR behaviour d4rl --run "$OUT/sac-$ENV" \
  --out "$DATA" --episodes 100 --expert "$EXPERT" --quiet
has() { [[ " $BACKBONES " == *" $1 "* ]]; }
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
  for s in $SEEDS; do [ -f "$RUNS/bpr-$s/state_encoder.json" ] || echo "$RUNS/bpr-$s pretrain $common --seed $s"; done
  for s in $SEEDS; do echo "$RUNS/td3bc-raw-$s train --algo td3bc --encoder raw --steps $AGENT_STEPS $common --seed $s"; done
} | xargs -P 2 -I{} bash -c 'job {}'
# Phase 2: TD3+BC on each frozen encoder, CQL's smoke runs, EDAC at its smaller budget.
cat > "$OUT/cql-cpu.json" <<'JSON'
{"cql": {"policy_eval_start": 1000}, "eval_every": 1000}
JSON
{
  if has cql; then
    echo "$RUNS/cql-raw-$FIRST train --algo cql --encoder raw --steps 2000 --config $OUT/cql-cpu.json $common --seed $FIRST"
    echo "$RUNS/cql-bpr-$FIRST train --algo cql --encoder $RUNS/bpr-$FIRST --steps 2000 --config $OUT/cql-cpu.json $common --seed $FIRST"
  fi
  if has edac; then
    echo "$RUNS/edac-bpr-$FIRST train --algo edac --encoder $RUNS/bpr-$FIRST --steps $EDAC_STEPS $common --seed $FIRST"
  fi
  for s in $SEEDS; do echo "$RUNS/td3bc-bpr-$s train --algo td3bc --encoder $RUNS/bpr-$s --steps $AGENT_STEPS $common --seed $s"; done
  if has edac; then
    echo "$RUNS/edac-raw-$FIRST train --algo edac --encoder raw --steps $EDAC_STEPS $common --seed $FIRST"
  fi
  # Co-training: a fresh encoder trained by BPR in every update, the agent on its features.
  if has cotrain; then
    echo "$RUNS/td3bc-cotrain-$FIRST train --algo td3bc --encoder raw --cotrain bpr --steps $AGENT_STEPS $common --seed $FIRST"
  fi
} | xargs -P 2 -I{} bash -c 'job {}'
$VBPR report --obs state "$RUNS"
