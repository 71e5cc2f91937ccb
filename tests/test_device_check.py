"""``benchmarks/device_check.sh --dry-run``: the GPU check's benchmark code runs on CPU, both dtypes, and reports
what the GPU run will. It runs the Monodepth2 step, which compiles in half the DeLightMono step's time; the
DeLightMono networks' bfloat16 path is tested in ``tests/test_models.py``, its float32 step by the training tests."""
import os
import pathlib
import subprocess
import sys

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]


@pytest.mark.slow
def test_device_check_dry_run_reports_both_dtypes():
  env = {**os.environ, "PYTHON": sys.executable}
  run = subprocess.run(["bash", str(ROOT / "benchmarks" / "device_check.sh"), "--dry-run"], cwd=ROOT, env=env,
                       capture_output=True, text=True, timeout=900)
  assert run.returncode == 0, run.stdout + run.stderr
  out = run.stdout
  assert "matmul float32" in out and "bfloat16" in out, out
  for dtype in ("float32", "bfloat16"):
    assert f"baseline     {dtype}" in out, out
  assert "images/s" in out and "GFLOP/step" in out and "of the bfloat16 matmul rate" in out, out
  assert "bfloat16 vs float32, baseline: largest relative loss difference over 2 steps" in out, out


def test_device_check_refuses_an_unknown_argument():
  run = subprocess.run(["bash", str(ROOT / "benchmarks" / "device_check.sh"), "--gpu"], cwd=ROOT,
                       capture_output=True, text=True, timeout=60)
  assert run.returncode == 2 and "unknown argument '--gpu'" in run.stderr
