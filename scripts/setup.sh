#!/usr/bin/env bash
# One-time set-up of everything vbpr needs besides Rust: system libraries for offscreen
# rendering (EGL, OSMesa) and for wgpu on CPU-only machines (Mesa lavapipe), and a Python venv
# with the pinned dm_control/MuJoCo (the env server) plus h5py/numpy (test fixtures, golden
# values). Idempotent: a second run only checks.
set -euo pipefail

VENV="${VBPR_VENV:-$HOME/.cache/vbpr/venv}"
APT_PACKAGES=(libegl1 libegl-mesa0 libgl1-mesa-dri libopengl0 libosmesa6 mesa-vulkan-drivers libvulkan1)

missing=()
for p in "${APT_PACKAGES[@]}"; do
  dpkg -s "$p" >/dev/null 2>&1 || missing+=("$p")
done
if [ ${#missing[@]} -gt 0 ]; then
  echo "setup: installing ${missing[*]}"
  SUDO=""
  [ "$(id -u)" -eq 0 ] || SUDO="sudo"
  $SUDO apt-get update -qq
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq "${missing[@]}" >/dev/null
fi

# gymnasium (with the imageio and packaging its MuJoCo envs import) hosts HalfCheetah/Hopper/
# Walker2d-v5 for the state-based half; it runs on the same mujoco.
# tensorboard and minari (without its `create` extra): their own readers check the event files
# and Minari datasets vbpr writes (tests/tensorboard.rs, tests/state_data.rs).
PY_PACKAGES=(mujoco==4.0.1 dm-control==1.0.52 h5py numpy pillow==13.0.0 gymnasium==1.4.0 imageio==2.38.2 packaging==26.4 tensorboard==2.22.0 minari==0.5.4)
if ! "$VENV/bin/python" -c "import dm_control, mujoco, h5py, numpy, PIL, gymnasium, imageio, packaging, tensorboard, minari; assert mujoco.__version__ == '4.0.1' and PIL.__version__ == '13.0.0' and gymnasium.__version__ == '1.4.0' and tensorboard.__version__ == '2.22.0' and minari.__version__ == '0.5.4'" 2>/dev/null; then
  echo "setup: creating Python env at $VENV"
  python3 -m venv "$VENV"
  "$VENV/bin/pip" install -q --upgrade pip
  "$VENV/bin/pip" install -q "${PY_PACKAGES[@]}"
fi
echo "setup: ok (python env $VENV)"
