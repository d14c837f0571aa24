#!/usr/bin/env bash
# Set up rgbtrack on a fresh Debian/Ubuntu machine: headless GL libraries, a venv, torch, the project.
#   bash scripts/setup.sh            # CPU torch (default), with the optional SAM2 adapter (SAM2=0: without)
#   TORCH_SPEC="torch==2.13.0" TORCH_INDEX=https://download.pytorch.org/whl/cu126 bash scripts/setup.sh   # CUDA
# Idempotent: rerunning it only installs what is missing.
set -euo pipefail
cd "$(dirname "$0")/.."
VENV=${VENV:-.venv}
TORCH_SPEC=${TORCH_SPEC:-torch==2.13.0}
PY=${PYTHON:-python3}

# EGL + mesa (llvmpipe) for offscreen rendering without a display or GPU.
need=()
for p in libegl1 libegl-mesa0 libgl1-mesa-dri libgles2; do
  dpkg -s "$p" >/dev/null 2>&1 || need+=("$p")
done
if [ ${#need[@]} -gt 0 ]; then
  if [ "$(id -u)" = 0 ]; then
    apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq "${need[@]}"
  elif command -v sudo >/dev/null; then
    sudo apt-get update -qq && sudo DEBIAN_FRONTEND=noninteractive apt-get install -y -qq "${need[@]}"
  else
    echo "setup: missing system packages ${need[*]} (install them as root)" >&2; exit 1
  fi
fi

[ -x "$VENV/bin/python" ] || "$PY" -m venv "$VENV"
"$VENV/bin/python" -m pip install -q --upgrade pip
# torch first: installed alone it takes the wheel you pick; afterwards the project's range keeps it.
if [ -n "${TORCH_INDEX:-}" ]; then
  "$VENV/bin/python" -m pip install -q "$TORCH_SPEC" --index-url "$TORCH_INDEX"
else
  "$VENV/bin/python" -m pip install -q "$TORCH_SPEC"
fi
"$VENV/bin/python" -m pip install -q -e ".[dev]"
# pyrender pins PyOpenGL==3.1.0, whose EGL module lacks EGLDeviceEXT that MuJoCo's EGL backend needs;
# 3.1.10 works for both (pip reports the pin as a conflict; it is expected).
"$VENV/bin/python" -m pip install -q "PyOpenGL==3.1.10" 2>&1 | grep -v "pyrender 0.1.45 requires PyOpenGL" || true
# The SAM2 adapter (mask_tracker.kind=sam2) and its test; SAM2=0 skips it. sam2 goes in without its
# dependencies: the PyPI torchvision it names needs a CUDA torch, and its video predictor does not use it
# (iopath it does). Without CUDA there is no extension to build, but its setup.py imports torch.
if [ "${SAM2:-1}" = 1 ]; then
  "$VENV/bin/python" -m pip install -q setuptools wheel "iopath>=0.1.10"
  SAM2_BUILD_CUDA=0 "$VENV/bin/python" -m pip install -q --no-build-isolation --no-deps "sam2==1.1.0"
fi
"$VENV/bin/python" -c "import rgbtrack.render.egl as e; e.check_gl()"
echo "setup: ok ($VENV)"
