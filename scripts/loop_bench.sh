#!/bin/bash
# Loop-level before/after (curves/structure-step4): the same state TD3+BC and pixel pretraining runs with two binaries,
# alternating, reading the updates/s each run reports. PAIRS (default 3) pairs; ONLY=state skips
# the pixel runs. Usage: STATE_DATA=DIR scripts/loop_bench.sh OLD_VBPR NEW_VBPR
set -e
OLD=$1; NEW=$2; W=${W:-/tmp/loopbench}; mkdir -p $W
[ -d $W/pix ] || $NEW synth --out $W/pix > /dev/null
echo '{"batch_size": 256, "log_every": 500, "eval_every": 100000, "eval_episodes": 1}' > $W/agent.json
echo '{"batch_size": 32, "zeta_every": 100000, "log_every": 10, "checkpoint_every": 100000}' > $W/pre.json
for i in $(seq "${PAIRS:-3}"); do
  for which in old new; do
    B=$OLD; [ $which = new ] && B=$NEW
    rm -rf $W/s-$which $W/p-$which
    $B train --obs state --algo td3bc --dataset halfcheetah-medium-v5 --data-dir ${STATE_DATA:?a folder with halfcheetah_medium-v5.hdf5, e.g. the one scripts/same_as_before.py writes} --config $W/agent.json --eval-workers 1 --device cpu --quiet --steps 4000 --out $W/s-$which 2>/dev/null >/dev/null
    s=$(python3 -c "
import json; L=[json.loads(l) for l in open('$W/s-$which/metrics.jsonl')]
print(round((L[-1]['step']-L[0]['step'])/(L[-1]['wall_s']-L[0]['wall_s']),1))")
    if [ "${ONLY:-}" = state ]; then echo "pair $i $which state_td3bc_b256 $s"; continue; fi
    $B pretrain --dataset $W/pix --config $W/pre.json --device cpu --quiet --steps 60 --out $W/p-$which 2>/dev/null >/dev/null
    p=$(python3 -c "import json; print(round(json.load(open('$W/p-$which/summary.json'))['updates_per_s'],2))")
    echo "pair $i $which state_td3bc_b256 $s pixel_pretrain_b32 $p"
  done
done
