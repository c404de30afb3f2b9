#!/bin/bash
#SBATCH --job-name=vbpr-slurm-check-pretrain
#SBATCH --array=0-1
#SBATCH --output=/tmp/sc7/sweep/slurm/logs/pretrain-%A_%a.out
#SBATCH --open-mode=append
#SBATCH --chdir=/tmp/sc7
#SBATCH --requeue
#SBATCH --signal=B:USR1@60
#SBATCH --partition=check
#SBATCH --time=00:10:00
#SBATCH --cpus-per-task=1
#SBATCH --mem=1G
# One vbpr run per array task (the command `vbpr sweep` runs locally), its output appended
# to the run's log.txt. SLURM's time-limit warning (USR1), a preemption or scancel (TERM) is
# passed to vbpr as SIGTERM: it checkpoints at the next update boundary and exits
# 75, and the task requeues itself; the command carries --resume.
set -uo pipefail
line=$((SLURM_ARRAY_TASK_ID + 1))
cmd=$(sed -n "${line}p" /tmp/sc7/sweep/slurm/pretrain.txt)
run=$(sed -n "${line}p" /tmp/sc7/sweep/slurm/pretrain.dirs)
mkdir -p "$run"
log="$run/log.txt"
if [ -f "$run/summary.json" ]; then
  echo "$run: finished already"
  exit 0
fi
if [ -n "${SLURM_CPUS_PER_TASK:-}" ]; then
  export RAYON_NUM_THREADS="$SLURM_CPUS_PER_TASK"
fi
task="${SLURM_ARRAY_JOB_ID}_${SLURM_ARRAY_TASK_ID}"
echo "== unix time $(date +%s): slurm task $task (job $SLURM_JOB_ID, restart ${SLURM_RESTART_COUNT:-0}) on $(hostname): $cmd" >> "$log"
echo "$task: $cmd"
eval "exec $cmd" >> "$log" 2>&1 &
child=$!
trap 'kill -TERM "$child" 2>/dev/null' USR1 TERM INT
# A trapped signal wakes `wait` early (status > 128) while vbpr is still checkpointing.
while :; do
  wait "$child"
  rc=$?
  if [ "$rc" -gt 128 ] && kill -0 "$child" 2>/dev/null; then
    continue
  fi
  break
done
echo "== unix time $(date +%s): exit status $rc" >> "$log"
echo "$task: exit status $rc"
if [ "$rc" -eq 75 ]; then
  if [ "${SLURM_RESTART_COUNT:-0}" -lt 20 ]; then
    echo "$task: interrupted after a checkpoint; requeueing job $SLURM_JOB_ID"
    scontrol requeue "$SLURM_JOB_ID"
    exit 0
  fi
  echo "$task: interrupted 20 times; not requeued again (resubmit to continue)"
fi
exit "$rc"
