#!/usr/bin/env bash
# The GPU check, one command: a fresh virtual environment with the CUDA build of the pinned jax, then
# benchmarks/device_step.py for both configs at 256x320 batch 12 in float32 and bfloat16 (images/s, compile time,
# memory, FLOPs, utilisation against the measured matmul rate, bfloat16's loss agreement). Run from anywhere:
#
#   bash benchmarks/device_check.sh                 # pip install -e ".[cuda12]" from PyPI (the pinned jax)
#   bash benchmarks/device_check.sh --wheels DIR    # the same, offline, from wheels downloaded beforehand with
#                                                   #   pip download -d DIR -e ".[cuda12]" on a machine online
#   bash benchmarks/device_check.sh --system-jax    # a machine that holds a CUDA jax already and cannot fetch one:
#                                                   #   the venv sees it (another version than the pin: printed)
#   bash benchmarks/device_check.sh --dry-run       # CPU, the Monodepth2 step at 32x32 batch 1 in both dtypes
#                                                   #   with $PYTHON (default python3): the same benchmark code,
#                                                   #   no install (tests/test_device_check.py runs it)
#
# It stops after DEVICE_CHECK_SECONDS (default 420) of benchmarking, so the whole check ends inside 8 minutes.
set -euo pipefail
cd "$(dirname "$0")/.."
mode=pypi wheels=""
while (($#)); do
  case "$1" in
    --dry-run) mode=dry ;;
    --system-jax) mode=system ;;
    --wheels) mode=wheels wheels="${2:?--wheels needs a directory}"; shift ;;
    *) echo "device_check.sh: unknown argument '$1' (expected --dry-run, --system-jax or --wheels DIR)" >&2; exit 2 ;;
  esac
  shift
done
budget="${DEVICE_CHECK_SECONDS:-420}"

if [[ $mode == dry ]]; then
  python="${PYTHON:-python3}"
  export JAX_PLATFORMS=cpu
  args=(--sizes 32x32 --batch 1 --steps 1 --warmup 1 --configs baseline --tolerance 1.0)
else
  venv="${DEVICE_CHECK_VENV:-/tmp/delightmono-device-venv}"
  rm -rf "$venv"
  case $mode in
    pypi) python3 -m venv "$venv" && "$venv/bin/pip" install -q -e ".[cuda12]" ;;
    wheels) python3 -m venv "$venv" && "$venv/bin/pip" install -q --no-index --find-links "$wheels" -e ".[cuda12]" ;;
    system) python3 -m venv --system-site-packages "$venv" && "$venv/bin/pip" install -q --no-deps -e . ;;
  esac
  python="$venv/bin/python"
  args=(--sizes 256x320 --batch 12)
fi

"$python" - <<'EOF'
import os
import jax
pinned = "0.10.1"
device = jax.devices()[0]
print(f"jax {jax.__version__} (pinned {pinned}{', NOT the pinned version' if jax.__version__ != pinned else ''}), "
      f"devices: {jax.devices()}")
if os.environ.get("JAX_PLATFORMS") != "cpu" and device.platform != "gpu":
  raise SystemExit(f"device_check.sh: jax found no GPU (its first device is {device}); is the CUDA build installed?")
EOF
timeout "$budget" "$python" -m benchmarks.device_step "${args[@]}"
