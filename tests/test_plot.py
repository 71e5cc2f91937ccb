"""`delightmono plot`: the series read from metrics.jsonl, the PNGs, and the message without matplotlib."""
import json
import sys

import pytest

from delightmono_jax import cli
from delightmono_jax.train import plot_cli


def _workdir(tmp_path):
  rows = [{"step": 1, "loss": 1.0, "loss/pe_image": 0.5, "grad_norm/depth": 2.0, "learning_rate": 1e-4},
          {"step": 2, "loss": 0.8, "loss/pe_image": float("nan"), "learning_rate": 1e-4},
          {"step": 2, "val/abs_rel": 0.2, "val/loss": 0.7},
          {"step": 3, "loss": 9.0},                # a resumed run logs step 3 again: the later row wins
          {"step": 3, "loss": 0.6}]
  text = "".join(json.dumps(r) + "\n" for r in rows) + '{"step": 4, "lo'   # cut by a crash
  (tmp_path / "metrics.jsonl").write_text(text)
  return tmp_path


def test_series_keep_the_last_row_of_a_step_and_skip_non_finite_and_cut_rows(tmp_path):
  series = plot_cli.read_series(_workdir(tmp_path) / "metrics.jsonl")
  assert series["loss"] == ([1, 2, 3], [1.0, 0.8, 0.6])
  assert series["loss/pe_image"] == ([1], [0.5]) and series["val/abs_rel"] == ([2], [0.2])


def test_plot_writes_one_png_per_panel_with_data(tmp_path, capsys):
  workdir = _workdir(tmp_path)
  assert cli.main(["plot", str(workdir)]) == 0
  names = sorted(p.name for p in (workdir / "plots").iterdir())
  assert names == ["gradients.png", "learning_rate.png", "losses.png", "validation.png"]
  for name in names:
    assert (workdir / "plots" / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
  assert "wrote" in capsys.readouterr().out


def test_plot_errors_are_clear(tmp_path, monkeypatch):
  with pytest.raises(FileNotFoundError, match="metrics.jsonl.*does not exist"):
    cli.main(["--debug", "plot", str(tmp_path / "nowhere")])
  monkeypatch.setitem(sys.modules, "matplotlib", None)
  with pytest.raises(ValueError, match=r"needs matplotlib.*\.\[plot\]"):
    plot_cli.plot(_workdir(tmp_path))
