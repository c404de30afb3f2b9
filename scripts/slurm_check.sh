#!/usr/bin/env bash
# The cluster path against a real SLURM: installs (Debian's slurmctld, slurmd, slurm-client,
# munge) and starts a single-node cluster on this machine when run as root, emits a tiny state
# sweep with `vbpr sweep --emit slurm` (td3bc and bpr+td3bc, 2 seeds, one BPR pretraining per
# seed), submits it with the emitted submit.sh and checks, on what SLURM actually did:
#   1. no agent run starts before its own pretraining ended, and the ones that need none are
#      not held back (per-run dependencies);
#   2. a deliberately broken pretraining (seed 1: a corrupt checkpoint planted in its folder)
#      fails with its error line, its one dependant is cancelled, every other run finishes;
#   3. one agent task warned mid-run as at its time limit (`scancel --signal=USR1 --batch`,
#      what `--signal=B:USR1@s` sends) checkpoints, exits 75, requeues itself and resumes: its
#      metrics and evaluations equal an uninterrupted run's of the same command;
#   4. a second `submit.sh` while the runs are queued submits nothing; re-emitting the sweep
#      with another seed leaves the first submission's frozen commands as they were;
#   5. a plain `scancel` of a running task (td3bc-1) in the middle of an evaluation — SIGTERM to
#      vbpr and its env servers at once — stops it between two episodes with exit 75 within
#      30 s, it stays cancelled (not requeued), and its resumed run equals an uninterrupted one; a task whose vbpr is SIGKILLed (bpr+td3bc-0) reads killed in
#      `--status`, even with its record rewritten to name another host; a profile naming a
#      partition that does not exist makes `submit.sh` exit non-zero;
#   6. `vbpr sweep --status` names every run's state; after the broken folder is repaired, a
#      second `submit.sh` runs what is left (the cancelled and killed runs resume) and `vbpr
#      report` reads the sweep.
# Usage: bash scripts/slurm_check.sh [WORK_DIR] [--keep FOLDER]   (needs a release build;
# VBPR=path/to/vbpr to use another). `.ci/run` runs it; ~2 minutes once SLURM is installed.
set -euo pipefail
cd "$(dirname "$0")/.."
REPO=$(pwd)
WORK=""
KEEP=""
while [ $# -gt 0 ]; do
  case "$1" in
    --keep) KEEP=$(realpath -m "$2"); shift 2 ;;
    *) WORK=$(realpath -m "$1"); shift ;;
  esac
done
WORK=${WORK:-$(mktemp -d /tmp/vbpr-slurm-check.XXXXXX)}
mkdir -p "$WORK"
VBPR=$(realpath "${VBPR:-${CARGO_TARGET_DIR:-target}/release/vbpr}")
PYTHON="${VBPR_PYTHON:-${VBPR_VENV:-$HOME/.cache/vbpr/venv}/bin/python}"
say() { echo "slurm-check: $*"; }
fail() { echo "slurm-check: FAILED: $*" >&2; exit 1; }
t0=$(date +%s)

# --- a single-node SLURM -----------------------------------------------------------------
[ "$(id -u)" -eq 0 ] || fail "needs root (it installs and starts slurmctld/slurmd)"
if ! command -v slurmctld >/dev/null || ! command -v slurmd >/dev/null || ! command -v munged >/dev/null; then
  say "installing slurmctld slurmd slurm-client munge"
  apt-get update -qq
  DEBIAN_FRONTEND=noninteractive apt-get install -y -qq slurmctld slurmd slurm-client munge >/dev/null
fi
host=$(hostname -s)
conf=/etc/slurm/slurm.conf
marker="# written by vbpr's scripts/slurm_check.sh"
if [ -f "$conf" ] && ! grep -qF "$marker" "$conf"; then
  fail "$conf exists and is not this script's: not touching a real cluster's configuration"
fi
mkdir -p /etc/slurm /var/spool/slurmctld /var/spool/slurmd /var/log/slurm /run/munge
cat > "$conf" <<EOF
$marker
ClusterName=vbprcheck
SlurmctldHost=$host
AuthType=auth/munge
# A requeued job waits cred_expire seconds before it may start again (SLURM's default 120 s, so
# that the old instance's credential has run out); 10 s keeps the check short.
AuthInfo=cred_expire=10
CredType=cred/munge
MpiDefault=none
ProctrackType=proctrack/linuxproc
TaskPlugin=task/none
SlurmUser=root
SlurmdUser=root
StateSaveLocation=/var/spool/slurmctld
SlurmdSpoolDir=/var/spool/slurmd
SlurmctldPidFile=/run/slurmctld.pid
SlurmdPidFile=/run/slurmd.pid
SlurmctldLogFile=/var/log/slurm/slurmctld.log
SlurmdLogFile=/var/log/slurm/slurmd.log
SchedulerType=sched/backfill
SchedulerParameters=sched_interval=1
SelectType=select/cons_tres
SelectTypeParameters=CR_CPU
JobAcctGatherType=jobacct_gather/none
AccountingStorageType=accounting_storage/none
ReturnToService=2
JobRequeue=1
KillWait=30
MinJobAge=600
NodeName=$host CPUs=$(nproc) RealMemory=4000 State=UNKNOWN
PartitionName=check Nodes=ALL Default=YES MaxTime=INFINITE State=UP
EOF
if [ ! -s /etc/munge/munge.key ]; then
  mungekey --create --force >/dev/null 2>&1 || dd if=/dev/urandom bs=1 count=1024 of=/etc/munge/munge.key 2>/dev/null
fi
chown munge:munge /etc/munge/munge.key /run/munge
chmod 400 /etc/munge/munge.key
pgrep -x munged >/dev/null || runuser -u munge -- /usr/sbin/munged
# A fresh controller state each time (-c), so job ids and old jobs do not carry over.
pkill -x slurmctld 2>/dev/null || true
pkill -x slurmd 2>/dev/null || true
# An earlier daemon still shutting down would report its old jobs to the new controller.
for _ in $(seq 50); do
  pgrep -x slurmd >/dev/null || pgrep -x slurmctld >/dev/null || break
  sleep 0.2
done
sleep 1
slurmctld -c
slurmd
stop_slurm() {
  scancel --user=root 2>/dev/null || true
  pkill -x slurmd 2>/dev/null || true
  pkill -x slurmctld 2>/dev/null || true
}
trap stop_slurm EXIT
for _ in $(seq 60); do
  st=$(sinfo -h -o %T 2>/dev/null || true)
  [ "$st" = idle ] && break
  # A node drained by an earlier check killed mid-way ("Kill task failed") comes back here.
  case "$st" in drain* | down*) scontrol update NodeName="$host" State=RESUME 2>/dev/null || true ;; esac
  sleep 1
done
sinfo -h -o %T | grep -qx idle || fail "the node did not come up (see /var/log/slurm/)"
say "SLURM $(sinfo -V | awk '{print $2}') up on $host ($(nproc) CPUs) after $(( $(date +%s) - t0 )) s"

# Wait (up to 90 s) for a run's first metrics line.
wait_for_metrics() {
  for _ in $(seq 900); do
    [ -s "$1/metrics.jsonl" ] && return 0
    sleep 0.1
  done
  fail "$(basename "$1") wrote no metrics (see $1/log.txt)"
}

# A stopped and resumed run's metrics and evaluations against the same command (its line of
# the sweep's train.txt) run into another folder without a stop.
same_as_uninterrupted() {
  local run=$1 straight="$WORK/$(basename "$1")-straight" cmd
  cmd=$(grep -F -- "--out $run " "$sweep/slurm/train.txt" || grep -F -- "--out $run" "$sweep/slurm/train.txt")
  eval "${cmd/--out $run/--out $straight}" > "$straight.log" 2>&1
  "$PYTHON" - "$run" "$straight" <<'EOF'
import json, os, sys
def lines(path):
    out = []
    for l in open(path):
        d = json.loads(l)
        d.pop("wall_s", None)
        out.append(d)
    return out
run, straight = sys.argv[1], sys.argv[2]
for f in ["metrics.jsonl", "eval.jsonl"]:
    x, y = lines(f"{run}/{f}"), lines(f"{straight}/{f}")
    assert x == y, f"{f}: {len(x)} vs {len(y)} lines"
    print(f"slurm-check: {os.path.basename(run)}: {f}: {len(x)} lines equal to the uninterrupted run's")
EOF
}

# --- a tiny state sweep ------------------------------------------------------------------
data="$WORK/data"
mkdir -p "$data"
# HalfCheetah-shaped episodes in D4RL's layout, written by h5py.
"$PYTHON" - "$data/halfcheetah_medium-v5.hdf5" <<'EOF'
import sys, numpy as np, h5py
rng = np.random.default_rng(0)
cols = {k: [] for k in ["observations", "next_observations", "actions", "rewards", "terminals", "timeouts"]}
for e in range(4):
    s = rng.uniform(-1, 1, 17).astype(np.float32)
    for t in range(250):
        a = rng.uniform(-1, 1, 6).astype(np.float32)
        n = (0.9 * s + 0.1 * np.resize(a, 17)).astype(np.float32)
        for k, v in [("observations", s), ("next_observations", n), ("actions", a),
                     ("rewards", np.float32(a.sum() + 0.5 * s[0])), ("terminals", False), ("timeouts", t == 249)]:
            cols[k].append(v)
        s = n
with h5py.File(sys.argv[1], "w") as f:
    for k, v in cols.items():
        f[k] = np.array(v, dtype=np.float32 if k not in ("terminals", "timeouts") else bool)
EOF
cat > "$WORK/sweep.json" <<EOF
{"name": "slurm-check", "datasets": ["halfcheetah-medium-v5"], "data_dir": "$data",
 "methods": ["td3bc", "bpr+td3bc"], "seeds": [0, 1], "device": "cpu",
 "pretrain": {"steps": 300, "batch_size": 32, "log_every": 100},
 "train": {"steps": 30000, "batch_size": 32, "log_every": 500, "eval_every": 5000, "eval_episodes": 5}}
EOF
cat > "$WORK/profile.json" <<'EOF'
{"all": {"partition": "check", "time": "00:30:00", "cpus_per_task": 1, "mem": "1G"},
 "pretrain": {"time": "00:10:00"},
 "warn_seconds": 60}
EOF
sweep="$WORK/sweep"
(cd "$WORK" && "$VBPR" sweep --config sweep.json --out sweep --emit slurm --slurm-profile profile.json) \
  | tee "$WORK/emit.txt"
grep -q "#SBATCH --cpus-per-task=1" "$sweep/slurm/train.sbatch" || fail "the profile is not in train.sbatch"
runs="$sweep/halfcheetah-medium-v5"
# The deliberate failure: a corrupt checkpoint where seed 1's pretraining will resume from.
mkdir -p "$runs/bpr-1/checkpoint"
echo "not json" > "$runs/bpr-1/checkpoint/state.json"

bash "$sweep/slurm/submit.sh" | tee "$WORK/submit-1.txt"
# At once, while the pretrainings run: the runs that need none were submitted with no
# dependency (SLURM may start them at once), the others are held by SLURM on theirs.
free=$(sed -n 's/^train \([0-9]*\) .*(no pretraining to wait for)$/\1/p' "$WORK/submit-1.txt")
held=$(sed -n 's/^train \([0-9]*\) .* after afterok:.*/\1/p' "$WORK/submit-1.txt" | head -1)
[ -n "$free" ] && [ -n "$held" ] || fail "submit 1 did not send a free and a held train job: $(cat "$WORK/submit-1.txt")"
free_dep=$(squeue -h -j "$free" -o %E | sort -u)
case "$free_dep" in "" | "(null)") ;; *) fail "job $free (runs needing no pretraining) waits on: $free_dep" ;; esac
squeue -h -r -j "$free" -o %r | grep -q Dependency && fail "job $free's tasks wait for a dependency"
held_dep=$(squeue -h -j "$held" -o %E | sort -u)
case "$held_dep" in afterok:*) ;; *) fail "job $held is not held on its pretraining by SLURM: '$held_dep'" ;; esac
say "runs needing no pretraining: job $free, no dependency; a dependant: job $held, held by SLURM on $held_dep"

# A second submit while every run is queued or running adds nothing.
queued_before=$(squeue -h -r -o %i | sort)
bash "$sweep/slurm/submit.sh" | tee "$WORK/submit-again.txt"
grep -q "nothing to submit" "$WORK/submit-again.txt" || fail "a second submit.sh submitted again: $(cat "$WORK/submit-again.txt")"
[ "$(squeue -h -r -o %i | sort)" = "$queued_before" ] || fail "a second submit.sh changed the queue"
# Another seed re-emitted into the same folder shifts every task index of the new lists; the
# submitted tasks read their own frozen copy, which stays as it was.
cp "$sweep/slurm/submissions/001/train.txt" "$WORK/frozen-train.txt"
sed 's/"seeds": \[0, 1\]/"seeds": [0, 1, 2]/' "$WORK/sweep.json" > "$WORK/sweep-3seeds.json"
(cd "$WORK" && "$VBPR" sweep --config sweep-3seeds.json --out sweep --emit slurm --slurm-profile profile.json --force >/dev/null)
cmp -s "$WORK/frozen-train.txt" "$sweep/slurm/submissions/001/train.txt" || fail "re-emitting changed a submission's frozen commands"
cmp -s "$WORK/frozen-train.txt" "$sweep/slurm/train.txt" && fail "the re-emitted train.txt did not change (the check checks nothing)"
(cd "$WORK" && "$VBPR" sweep --config sweep.json --out sweep --emit slurm --slurm-profile profile.json --force >/dev/null)
say "a second submit added nothing; re-emitting with a third seed left submission 001's commands as they were"

# A refused sbatch (a partition that does not exist) is a failed submit.sh.
sed 's/"partition": "check"/"partition": "no-such-partition"/' "$WORK/profile.json" > "$WORK/profile-bad.json"
(cd "$WORK" && "$VBPR" sweep --config sweep.json --out sweep-bad --emit slurm --slurm-profile profile-bad.json >/dev/null)
if bash "$WORK/sweep-bad/slurm/submit.sh" > "$WORK/submit-bad.txt" 2>&1; then
  fail "submit.sh exited 0 with a partition that does not exist: $(cat "$WORK/submit-bad.txt")"
fi
grep -qi "partition" "$WORK/submit-bad.txt" || fail "the failed submit.sh does not say why: $(cat "$WORK/submit-bad.txt")"
say "a profile naming no-such-partition: submit.sh exits non-zero ($(tail -1 "$WORK/submit-bad.txt" | cut -c1-120))"


# The victim: td3bc-0 (starts at once). Warn it as SLURM would before its time limit once its
# first metrics are written; its requeued task starts again once SLURM's hold (cred_expire)
# has passed.
victim="$runs/td3bc-0"
wait_for_metrics "$victim"
job=$(sed -n 's/.*slurm task [0-9_]* (job \([0-9]*\),.*/\1/p' "$victim/log.txt" | head -1)
[ -n "$job" ] || fail "no job id in $victim/log.txt"
say "warning job $job (td3bc-0) with USR1 as at its time limit"
scancel --signal=USR1 --batch "$job"
for _ in $(seq 300); do
  grep -q "exit status 75" "$victim/log.txt" 2>/dev/null && break
  sleep 0.1
done
grep -q "exit status 75" "$victim/log.txt" || fail "td3bc-0 did not stop with 75: $(tail -3 "$victim/log.txt")"
for _ in $(seq 100); do
  grep -q "restart 1" "$victim/log.txt" && break
  squeue -h -j "$job" -o %T 2>/dev/null | grep -q PENDING && break
  sleep 0.1
done
grep -q "restart 1" "$victim/log.txt" || squeue -h -j "$job" -o %T | grep -q PENDING \
  || fail "job $job was not requeued: $(scontrol show job "$job" | grep -o 'JobState=[A-Z]*')"

# A plain scancel of a running task: checkpoint, exit 75, not requeued.
cancelled="$runs/td3bc-1"
wait_for_metrics "$cancelled"
ctask=$(sed -n 's/.*slurm task \([0-9]*_[0-9]*\) (job.*/\1/p' "$cancelled/log.txt" | head -1)
[ -n "$ctask" ] || fail "no slurm task in $cancelled/log.txt"
# The metrics line of every 10th (5000 updates) is written just before that evaluation.
n=$(wc -l < "$cancelled/metrics.jsonl")
target=$(( (n / 10 + 1) * 10 ))
for _ in $(seq 1200); do
  [ "$(wc -l < "$cancelled/metrics.jsonl")" -ge "$target" ] && break
  sleep 0.05
done
[ "$(wc -l < "$cancelled/metrics.jsonl")" -ge "$target" ] || fail "td3bc-1 did not reach its next evaluation"
say "cancelling task $ctask (td3bc-1) with a plain scancel as its evaluation at update $(( target * 500 )) starts"
t_cancel=$(date +%s)
scancel "$ctask"
for _ in $(seq 600); do
  grep -q "exit status 75" "$cancelled/log.txt" 2>/dev/null && break
  sleep 0.1
done
grep -q "exit status 75" "$cancelled/log.txt" || fail "td3bc-1 did not stop with 75 on scancel: $(tail -3 "$cancelled/log.txt")"
t_exit=$(sed -n 's/^== unix time \([0-9]*\): exit status 75$/\1/p' "$cancelled/log.txt" | tail -1)
[ $(( t_exit - t_cancel )) -le 30 ] || fail "td3bc-1 took $(( t_exit - t_cancel )) s to stop after scancel"
grep -q "stopped by SIGTERM during the evaluation at update $(( target * 500 ))" "$cancelled/log.txt" \
  || fail "td3bc-1 was not stopped inside its evaluation: $(grep -m1 'stopped by' "$cancelled/log.txt")"
grep -q "env server .* died" "$cancelled/log.txt" && fail "an env server died of the cancel's SIGTERM"
grep -q "not requeued" "$cancelled/log.txt" || fail "td3bc-1's task script did not say it would not requeue"
say "scancel mid-evaluation: td3bc-1 stopped between episodes with 75 after $(( t_exit - t_cancel )) s (its not being requeued is checked once the queue drained)"

# A SIGKILLed vbpr (the OOM killer, KillWait): its record still says running.
killed="$runs/bpr-td3bc-0"
wait_for_metrics "$killed"
kpid=$("$PYTHON" -c 'import json,sys; print(json.load(open(sys.argv[1]))["pid"])' "$killed/run-status.json")
say "SIGKILL to bpr+td3bc-0's vbpr (pid $kpid)"
kill -9 "$kpid"
for _ in $(seq 100); do
  grep -q "exit status 137" "$killed/log.txt" 2>/dev/null && break
  sleep 0.1
done
grep -q "exit status 137" "$killed/log.txt" || fail "no exit status 137 in $killed/log.txt"
# Wait for the queue to drain.
for _ in $(seq 900); do
  [ -z "$(squeue -h -o %i)" ] && break
  sleep 1
done
[ -z "$(squeue -h -o %i)" ] || { squeue; fail "jobs still queued after 15 minutes"; }
squeue -h -r -o %i | grep -qx "$ctask" && fail "the cancelled task $ctask is queued again"
grep -q "restart 1" "$cancelled/log.txt" && fail "the cancelled td3bc-1 ran again"
say "the cancelled td3bc-1 stayed cancelled"
# As a login node would see it: the record names another host.
"$PYTHON" - "$killed/run-status.json" <<'EOF'
import json, sys
r = json.load(open(sys.argv[1]))
assert r["state"] == "running", r
r["host"] = "some-other-node"
json.dump(r, open(sys.argv[1], "w"))
EOF
"$VBPR" sweep --status "$sweep" | tee "$WORK/status-1.txt"

# --- checks ------------------------------------------------------------------------------
state_of() {
  awk -v run="$1" '{ for (i = 1; i < NF; i++) if ($i == "halfcheetah-medium-v5" && $(i + 1) == run) print $1 }' \
    "$WORK/status-1.txt"
}
[ "$(state_of bpr-0)" = finished ] || fail "bpr-0 did not finish"
[ "$(state_of bpr-1)" = failed ] || fail "bpr-1 is not failed"
grep -F " bpr-1 " "$WORK/status-1.txt" | grep -q "state.json" || fail "bpr-1's error line does not name the corrupt file"
[ "$(state_of bpr+td3bc-1)" = not ] || fail "bpr+td3bc-1 (whose pretraining failed) is not 'not started'"
[ "$(state_of td3bc-0)" = finished ] || fail "td3bc-0 did not finish"
[ "$(state_of td3bc-1)" = interrupted ] || fail "the cancelled td3bc-1 is not interrupted"
[ "$(state_of bpr+td3bc-0)" = interrupted ] || fail "the SIGKILLed bpr+td3bc-0 is not interrupted"
grep -F " bpr+td3bc-0 " "$WORK/status-1.txt" | grep -q "killed: exit status 137" \
  || fail "bpr+td3bc-0 does not read killed: $(grep -F " bpr+td3bc-0 " "$WORK/status-1.txt")"
grep -F " td3bc-1 " "$WORK/status-1.txt" | grep -q "SIGTERM" \
  || fail "td3bc-1 does not say it was stopped: $(grep -F " td3bc-1 " "$WORK/status-1.txt")"
[ ! -e "$runs/bpr-td3bc-1/log.txt" ] || fail "bpr+td3bc-1 ran although its pretraining failed"

# Per-run dependency: each run's first start (log header) against its pretraining's end.
first_start() { sed -n 's/^== unix time \([0-9]*\): slurm task.*/\1/p' "$1/log.txt" | head -1; }
last_end() { sed -n 's/^== unix time \([0-9]*\): exit status 0$/\1/p' "$1/log.txt" | tail -1; }
pre_end=$(last_end "$runs/bpr-0")
dep_start=$(first_start "$runs/bpr-td3bc-0")
[ "$dep_start" -ge "$pre_end" ] || fail "bpr+td3bc-0 started ($dep_start) before bpr-0 ended ($pre_end)"
say "dependencies: bpr+td3bc-0 started at $dep_start >= bpr-0's end $pre_end; td3bc-0 (none) at $(first_start "$victim")"

# The requeued run: two attempts (75, then 0), resumed mid-run, equal to an uninterrupted one.
grep -q "restart 1" "$victim/log.txt" || fail "td3bc-0 has no second (requeued) attempt"
[ "$(grep -c '^== unix time .*: exit status 75$' "$victim/log.txt")" = 1 ] || fail "td3bc-0: not one 75"
stop_at=$(sed -n 's/.*stopped by SIG[A-Z0-9]* at update \([0-9]*\);.*/\1/p' "$victim/log.txt" | head -1)
[ -n "$stop_at" ] || fail "td3bc-0's log has no 'stopped by ... at update N' line"
# The requeued attempt continued from that checkpoint (a restart from update 0 would write the
# same files under fixed seeds, and pass the comparison below).
grep -q "resuming at update $stop_at\$" "$victim/log.txt" || fail "td3bc-0's second attempt did not resume at update $stop_at"
same_as_uninterrupted "$victim" || fail "the requeued run's files differ from an uninterrupted run's"
say "td3bc-0 stopped at update $stop_at, requeued, resumed and finished as if never stopped"

# --- repair and resubmit: what is left runs, finished runs end at once ------------------------
rm -rf "$runs/bpr-1/checkpoint"
bash "$sweep/slurm/submit.sh" | tee "$WORK/submit-2.txt"
# What is left: the repaired pretraining and its dependant, the cancelled and the killed runs.
grep -q "^pretrain .* \[1\]" "$WORK/submit-2.txt" || fail "submit 2 did not submit bpr-1 alone: $(cat "$WORK/submit-2.txt")"
for _ in $(seq 900); do
  [ -z "$(squeue -h -o %i)" ] && break
  sleep 1
done
"$VBPR" sweep --status "$sweep" | tee "$WORK/status-2.txt"
head -1 "$WORK/status-2.txt" | grep -q "^6 runs: 6 finished" || fail "not every run finished after the resubmission"
# The run cancelled mid-evaluation, resumed by submit 2, equals an uninterrupted run.
same_as_uninterrupted "$cancelled" || fail "the cancelled and resumed run's files differ from an uninterrupted run's"
"$VBPR" report "$sweep" > "$WORK/report.txt" 2>&1 || { cat "$WORK/report.txt"; fail "vbpr report failed"; }
[ -s "$sweep/report.json" ] || fail "vbpr report wrote no report.json"
"$PYTHON" - "$sweep/report.json" <<'EOF' || fail "vbpr report's rows are not both methods over both seeds"
import json, sys
rows = json.load(open(sys.argv[1]))
got = sorted((r["encoder"], r["seeds"], r["agent_updates"]) for r in rows)
assert got == [("bpr", 2, 30000), ("raw", 2, 30000)], got
print("slurm-check: vbpr report: td3bc raw and on BPR, 2 seeds each, 30000 updates")
EOF
elapsed=$(( $(date +%s) - t0 ))
say "passed in ${elapsed} s ($WORK)"

if [ -n "$KEEP" ]; then
  # What a reader needs to see the run: the scripts, the status tables, each run's log and
  # results (no checkpoints, no policy weights), and the report.
  rm -rf "$KEEP"
  mkdir -p "$KEEP"
  cp "$WORK"/{sweep.json,profile.json,emit.txt,submit-1.txt,submit-again.txt,submit-bad.txt,submit-2.txt,status-1.txt,status-2.txt} "$KEEP/"
  cp -r "$sweep/slurm" "$KEEP/slurm"
  (cd "$sweep" && find . \( -name checkpoint -o -name slurm \) -prune -o -type f \( -name '*.json' -o -name '*.jsonl' -o -name '*.txt' -o -name '*.md' -o -name '*.png' \) ! -name state_policy.json -print) \
    | while read -r f; do mkdir -p "$KEEP/sweep/$(dirname "$f")"; cp "$sweep/$f" "$KEEP/sweep/$f"; done
  echo "$elapsed" > "$KEEP/seconds.txt"
  say "kept in $KEEP"
fi
