"""`delightmono train` as a user runs it, with the shipped `tiny` config by name: train, resume, evaluate."""
import json

import numpy as np
import pytest

from delightmono_jax import cli
from delightmono_jax.data.synthetic import render_dataset


@pytest.mark.slow
def test_train_tiny_resume_then_evaluate_from_the_command_line(tmp_path, capsys):
  data = str(render_dataset(tmp_path / "data", "tiny", seed=3, sequences=3, frames=8, height=64, width=64))
  workdir = str(tmp_path / "run")
  # Monodepth2's terms only: the commands' plumbing is under test, and the full step compiles for minutes here.
  baseline = ("loss.use_pe_reflectance=false", "loss.use_degradation=false", "loss.use_reconstruction=false",
              "loss.use_ratio=false", "train.epochs=10", "train.evaluate_test=false")
  assert cli.main(["train", "--config", "tiny", "--data", data, "--workdir", workdir, *baseline,
                   "train.max_steps=2"]) == 0
  assert cli.main(["train", "--config", "tiny", "--data", data, "--workdir", workdir, "--resume",
                   *baseline]) == 0
  printed = capsys.readouterr()
  assert "resuming with changed settings" in printed.out + printed.err       # max_steps 2 -> 4, stated
  steps = [json.loads(line)["step"] for line in (tmp_path / "run" / "metrics.jsonl").read_text().splitlines()]
  train_steps = sorted(set(steps))
  assert train_steps == [1, 2, 3, 4]
  assert sorted(p.name for p in (tmp_path / "run" / "checkpoints").iterdir() if p.name.isdigit())[-1] == "4"
  out = tmp_path / "report"
  assert cli.main(["evaluate", "--checkpoint", workdir, "--data", data, "--split", "test", "--out", str(out)]) == 0
  report = json.loads((tmp_path / "report.json").read_text())
  depth = report["depth"]
  test_frames = len((tmp_path / "data" / "splits" / "test_files.txt").read_text().splitlines())
  assert depth["num_frames"] == test_frames > 0
  assert np.isfinite(depth["metrics"]["abs_rel"]) and 0 < depth["metrics"]["a1"] <= 1
  assert (tmp_path / "report.csv").is_file()
