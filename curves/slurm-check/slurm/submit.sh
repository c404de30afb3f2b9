#!/bin/bash
# Submits the sweep: pretrainings as one array; agent runs that need none as one array,
# starting at once; the agent runs that need a pretraining as an array waiting for that
# task alone (a failed pretraining cancels only its own dependants). Finished runs end at
# once, so running this again submits what is left. Job ids: /tmp/sc7/sweep/slurm/submitted.txt
set -euo pipefail
submit() {
  local id
  id=$(sbatch --parsable "$@")
  echo "${id%%;*}"
}
echo "== $(date +%s) submit" >> /tmp/sc7/sweep/slurm/submitted.txt
pre=$(submit /tmp/sc7/sweep/slurm/pretrain.sbatch)
echo "pretrain $pre (2 tasks)" | tee -a /tmp/sc7/sweep/slurm/submitted.txt
id=$(submit --array=0,1 /tmp/sc7/sweep/slurm/train.sbatch)
echo "train $id [0,1] (no pretraining)" | tee -a /tmp/sc7/sweep/slurm/submitted.txt
id=$(submit --array=2 --dependency=afterok:${pre}_0 --kill-on-invalid-dep=yes /tmp/sc7/sweep/slurm/train.sbatch)
echo "train $id [2] after pretrain ${pre}_0" | tee -a /tmp/sc7/sweep/slurm/submitted.txt
id=$(submit --array=3 --dependency=afterok:${pre}_1 --kill-on-invalid-dep=yes /tmp/sc7/sweep/slurm/train.sbatch)
echo "train $id [3] after pretrain ${pre}_1" | tee -a /tmp/sc7/sweep/slurm/submitted.txt
