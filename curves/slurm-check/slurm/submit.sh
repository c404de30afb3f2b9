#!/bin/bash
# Submits what is left of the sweep: the runs neither finished nor queued, each pretraining's
# dependants waiting for it alone; exits non-zero when any sbatch fails (vbpr sweep --submit).
exec /root/.cache/vbpr-target/release/vbpr sweep --submit /tmp/vbpr-slurm-check.dkdZur/sweep/slurm "$@"
