#!/usr/bin/env bash
# The GPU side of the speed table in one short run (≈ 5–8 minutes on one NVIDIA GPU): vbpr on
# wgpu — batches from the GPU-resident frame store (the default there) and, beside them,
# CPU-assembled batches — and the same script's PyTorch twins on CUDA, at batch 256, one table.
#
#   bash scripts/gpu_bench.sh [OUT=curves/bench/gpu]
#
# Env: VBPR (a built binary; default: build target/release/vbpr here), TORCH_PYTHON (a Python
# with CUDA torch; default python3 — the PyTorch column stays empty if it has none), STEPS /
# WARMUP (timed / untimed updates per bench, default 30 / 5), BENCHES / BATCH (default: the list
# below / 256), FEATURES (cargo features for the
# build, e.g. gpu-tuned: autotune + fusion; with fusion the frame store is not GPU-resident).
# Targets from the speed issue, on an H100: BPR ≥ 340 updates/s at b256 and ≥ 2× PyTorch.
set -euo pipefail
OUT=${1:-curves/bench/gpu}
STEPS=${STEPS:-30}
WARMUP=${WARMUP:-5}
BENCHES=${BENCHES:-bpr,drqbc_scratch,drqbc_frozen_shift,drqbc_frozen_conv_shift,drqbc_cached,batch}
BATCH=${BATCH:-256}
TORCH_PYTHON=${TORCH_PYTHON:-python3}
mkdir -p "$OUT"
{
  date -u
  nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv,noheader 2>/dev/null ||
    echo "nvidia-smi: not found"
} | tee "$OUT/machine.txt"
if [ -z "${VBPR:-}" ]; then
  cargo build --release ${FEATURES:+--features "$FEATURES"}
  VBPR=target/release/vbpr
fi
# The adapter wgpu will use (the table is only meaningful on a hardware GPU).
"$VBPR" bench --devices gpu --benches batch --batch-sizes 32 --steps 1 --warmup 1 --load-shards 0 \
  2>&1 | tee -a "$OUT/machine.txt" | tail -1
python3 scripts/speed_table.py --device gpu --vbpr "$VBPR" --torch-python "$TORCH_PYTHON" \
  --benches "$BENCHES" --batch-sizes "$BATCH" --repeats 1 --steps "$STEPS" --warmup "$WARMUP" \
  --cpu-batches-too --allow-missing-torch --out "$OUT"
