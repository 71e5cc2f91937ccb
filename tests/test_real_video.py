"""The provided real laparoscopy clip end to end: prepare (field of view found, cropped, intrinsics assumed), a few
training steps at the tiny config's size, evaluate against a sparse ground truth made here, and predict on its
frames at full resolution. The clip lives outside the repository and is never copied into it (its path is
``CLIP`` below); the test skips, saying why, when it is absent."""
import json
import os
import pathlib

import cv2
import numpy as np
import pytest

from delightmono_jax import cli
from delightmono_jax.data import fov_mask
from delightmono_jax.eval import export

# a laparoscopy video of at least 40 frames (1280x720 with black borders, as the README's): DELIGHTMONO_REAL_CLIP, or
# where the development workspace keeps one, beside the checkout
CLIP = pathlib.Path(os.environ.get("DELIGHTMONO_REAL_CLIP") or pathlib.Path(__file__).resolve().parents[2] / "shared" /
                    "data" / "real" / "laparoscopy_cholecystectomy.mp4")
CONFIG = '''
import dataclasses
from delightmono_jax import config


def get_config():
  cfg = config.Config(name="real_clip")
  return dataclasses.replace(
      cfg, data=dataclasses.replace(cfg.data, dataset="folder", height=64, width=64),
      loss=dataclasses.replace(cfg.loss, mask_saturated=True),
      train=dataclasses.replace(cfg.train, batch_size=2, max_steps=2, log_every=1, image_every=0))
'''

pytestmark = [pytest.mark.slow,
              pytest.mark.skipif(not CLIP.is_file(),
                                 reason=f"no real clip at {CLIP} (set DELIGHTMONO_REAL_CLIP to a video file)")]


def test_the_real_clip_goes_through_prepare_train_evaluate_and_predict(tmp_path, monkeypatch, capsys):
  monkeypatch.setenv("DELIGHTMONO_CACHE", str(tmp_path / "cache"))
  prepared = tmp_path / "prepared"
  assert cli.main(["prepare", "video", "--video", str(CLIP), "--out", str(prepared), "--every", "25", "--fov-deg",
                   "70", "--crop"]) == 0
  printed = capsys.readouterr().out
  assert "10 frame(s)" in printed and "warning: the intrinsics are assumed" in printed
  # the clip's circle spans about columns 50..1193 of the 1280 and is cut by the frame's top and its bottom rows,
  # whose last four are black
  camera = json.loads((prepared / "intrinsics.json").read_text())
  x0, y0, x1, y1 = camera["crop_box"]
  assert 40 <= x0 <= 60 and 1183 <= x1 <= 1203 and y0 == 0 and 700 <= y1 <= 720
  assert (camera["width"], camera["height"]) == (x1 - x0, y1) and "--fov-deg 70" in camera["assumed"]
  mask = fov_mask.read(str(prepared / "mask.png"))
  assert mask.shape == (y1, x1 - x0) and 0.75 < mask.mean() < 0.95
  assert not mask[:40, :40].any() and not mask[-40:, -40:].any() and mask[300:420, 400:700].all()
  assert cv2.imread(str(prepared / "000009.png")).shape == (y1, x1 - x0, 3)

  config_file = tmp_path / "real_clip.py"
  config_file.write_text(CONFIG)
  workdir = tmp_path / "run"
  assert cli.main(["train", "--config", str(config_file), "--data", str(prepared), "--workdir", str(workdir)]) == 0
  metrics = [json.loads(line) for line in (workdir / "metrics.jsonl").read_text().splitlines()]
  assert [row["step"] for row in metrics] == [1, 2] and all(np.isfinite(row["loss"]) for row in metrics)

  # A sparse ground truth (SfM-like points on a slanted plane) for three frames; points outside the view too.
  rng = np.random.default_rng(0)
  (prepared / "depth").mkdir()
  for n in (2, 5, 8):
    depth = np.zeros(mask.shape, np.float32)
    rows, cols = rng.integers(0, y1, 400), rng.integers(0, x1 - x0, 400)
    depth[rows, cols] = 40.0 + 0.05 * cols + 0.02 * rows
    np.save(prepared / "depth" / f"{n:06d}.npy", depth)
  assert cli.main(["evaluate", "--checkpoint", str(workdir), "--data", str(prepared), "--out",
                   str(tmp_path / "eval")]) == 0
  report = json.loads((tmp_path / "eval.json").read_text())
  assert report["dataset"] == "folder" and report["depth"]["num_frames"] == 3
  assert all(np.isfinite(v) for v in report["depth"]["metrics"].values())

  out = tmp_path / "predicted"
  assert cli.main(["predict", "--checkpoint", str(workdir), "--input", str(prepared), "--out", str(out), "--outputs",
                   "depth,reflectance,illumination,ply", "--video-out", "--batch-size", "5"]) == 0
  assert "ETA" in capsys.readouterr().err
  for n in range(10):
    name = f"{n:06d}"
    depth = np.load(out / "depth" / f"{name}.npy")
    assert depth.shape == mask.shape
    assert np.isfinite(depth[mask]).all() and (depth[mask] > 0).all() and np.isnan(depth[~mask]).all()
    png = cv2.imread(str(out / "depth_png" / f"{name}.png"), cv2.IMREAD_UNCHANGED)
    assert (png[~mask] == 0).all() and (png[mask] > 0).all()
    for sub in ("depth_color", "reflectance", "illumination"):
      image = cv2.imread(str(out / sub / f"{name}.png"), cv2.IMREAD_UNCHANGED)
      assert image.shape[:2] == mask.shape and (image[~mask] == 0).all(), sub
    points, _ = export.read_ply(out / "ply" / f"{name}.ply")
    assert len(points) == mask.sum() and np.isfinite(points).all()
  assert cv2.imread(str(out / "montage" / "000000.png")).shape[1] <= 1920
  assert (out / "montage.mp4").stat().st_size > 0

