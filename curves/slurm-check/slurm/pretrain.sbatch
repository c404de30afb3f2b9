#!/bin/bash
#SBATCH --job-name=vbpr-slurm-check-pretrain
#SBATCH --array=0-1
#SBATCH --output=/tmp/vbpr-slurm-check.dkdZur/sweep/slurm/logs/pretrain-%A_%a.out
#SBATCH --open-mode=append
#SBATCH --chdir=/tmp/vbpr-slurm-check.dkdZur
#SBATCH --requeue
#SBATCH --signal=B:USR1@60
#SBATCH --partition=check
#SBATCH --time=00:10:00
#SBATCH --cpus-per-task=1
#SBATCH --mem=1G
# One vbpr run per array task (the command `vbpr sweep` runs locally), its output appended
# to the run's log.txt. SLURM's time-limit warning (USR1) is passed to vbpr as SIGTERM: it
# checkpoints at the next update boundary and exits 75, and the task requeues
# itself (the command carries --resume). A SIGTERM or SIGINT of the task's own (scancel, a
# preemption) is passed on the same way, but the task is not requeued: a cancel stays a cancel.
set -uo pipefail
sub="${1:?usage: sbatch pretrain.sbatch SUBMISSION_FOLDER (submit.sh passes it)}"
line=$((SLURM_ARRAY_TASK_ID + 1))
cmd=$(sed -n "${line}p" "$sub/pretrain.txt")
run=$(sed -n "${line}p" "$sub/pretrain.dirs")
task="${SLURM_ARRAY_JOB_ID}_${SLURM_ARRAY_TASK_ID}"
if [ -z "$cmd" ] || [ -z "$run" ]; then
  echo "$task: no line $line in $sub/pretrain.txt and pretrain.dirs: nothing to run" >&2
  exit 2
fi
mkdir -p "$run"
log="$run/log.txt"
if [ -f "$run/summary.json" ]; then
  echo "$run: finished already"
  exit 0
fi
if [ -n "${SLURM_CPUS_PER_TASK:-}" ]; then
  export RAYON_NUM_THREADS="$SLURM_CPUS_PER_TASK"
fi
echo "== unix time $(date +%s): slurm task $task (job $SLURM_JOB_ID, restart ${SLURM_RESTART_COUNT:-0}) on $(hostname): $cmd" >> "$log"
echo "$task: $cmd"
eval "exec $cmd" >> "$log" 2>&1 &
child=$!
warned=0
stopped=""
trap 'warned=1; kill -TERM "$child" 2>/dev/null' USR1
trap 'stopped=TERM; kill -TERM "$child" 2>/dev/null' TERM
trap 'stopped=INT; kill -TERM "$child" 2>/dev/null' INT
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
if [ "$rc" -eq 75 ] && [ -n "$stopped" ]; then
  echo "vbpr task $task: stopped by SIG$stopped (scancel or a preemption): not requeued" | tee -a "$log"
elif [ "$rc" -eq 75 ] && [ "$warned" -eq 1 ]; then
  if [ "${SLURM_RESTART_COUNT:-0}" -le 20 ]; then
    echo "$task: warned at the time limit, checkpointed; requeueing job $SLURM_JOB_ID"
    if scontrol requeue "$SLURM_JOB_ID"; then
      exit 0
    fi
    echo "vbpr task $task: scontrol requeue failed: exiting 75 so no dependant starts (resubmit to continue)" | tee -a "$log"
  else
    echo "vbpr task $task: interrupted 20 times; not requeued again (resubmit to continue)" | tee -a "$log"
  fi
fi
exit "$rc"
