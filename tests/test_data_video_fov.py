"""A scope's video: the field of view found, cropped, carried into the items; assumed intrinsics; folder ground
truth (depth and poses)."""
import json

import cv2
import numpy as np
import pytest

from delightmono_jax import cli
from delightmono_jax.data import build_dataset, fov_mask, image_io, intrinsics
from tests import data_trees as trees


def _within(mask, truth, pixels):
  """``mask`` lies inside ``truth`` and covers all of it but a band of ``pixels`` along its edge."""
  shrunk = cv2.erode(truth.astype(np.uint8), np.ones((2 * pixels + 1,) * 2, np.uint8),
                     borderType=cv2.BORDER_REPLICATE).astype(bool)
  return not (mask & ~truth).any() and not (shrunk & ~mask).any()


def test_the_field_of_view_is_found_within_a_few_pixels():
  frames, disc = trees.scope_frames()
  mask = fov_mask.estimate(iter(frames), "test frames")
  assert _within(mask, disc, fov_mask.MARGIN + 1)
  assert not _within(mask, disc, fov_mask.MARGIN - 1)      # the margin is really there
  assert mask[48, 64]                                      # the always-dark patch inside is not the border
  assert frames[0][1:6, 1:7].min() == 255 and not mask[1:6, 1:7].any()   # nor is an overlay in the border
  x0, y0, x1, y1 = fov_mask.bounding_box(mask)
  assert y0 == 0 and y1 == 96 and abs(x0 - 8) <= fov_mask.MARGIN + 1 and abs(x1 - 120) <= fov_mask.MARGIN + 1
  with pytest.raises(ValueError, match="no field of view found"):
    fov_mask.estimate(iter(np.zeros((3, 16, 16, 3), np.uint8)), "dark frames")


def _prepare(tmp_path, *flags):
  frames, disc = trees.scope_frames()
  video = trees.write_lossless_video(str(tmp_path / "in" / "scope.avi"), frames)
  out = tmp_path / "out"
  assert cli.main(["prepare", "video", "--video", video, "--out", str(out), *flags]) == 0
  return frames, disc, out


def test_prepare_video_crops_to_the_field_of_view_and_assumes_the_camera(tmp_path, capsys):
  frames, disc, out = _prepare(tmp_path, "--fov-deg", "90", "--crop")
  printed = capsys.readouterr().out
  assert "field of view (estimated from the video)" in printed and "cropped to its bounding box" in printed
  assert "assumed from --fov-deg 90" in printed and "warning: the intrinsics are assumed" in printed
  mask = fov_mask.estimate(iter(frames), "frames")
  x0, y0, x1, y1 = fov_mask.bounding_box(mask)
  written = image_io.read_rgb(str(out / "000000.png"))
  np.testing.assert_array_equal(written, frames[0][y0:y1, x0:x1])
  np.testing.assert_array_equal(fov_mask.read(str(out / "mask.png")), mask[y0:y1, x0:x1])
  saved = json.loads((out / "intrinsics.json").read_text())
  assert (saved["width"], saved["height"]) == (x1 - x0, y1 - y0) and saved["crop_box"] == [x0, y0, x1, y1]
  assert "--fov-deg 90" in saved["assumed"] and "only relative" in saved["warning"]
  # 90 degrees across the view's width: f = width / 2 in pixels; the principal point is the view's centre
  k_norm, hw = image_io.read_intrinsics_json(str(out / "intrinsics.json"))
  k = intrinsics.normalised_to_pixels(k_norm, *hw)
  np.testing.assert_allclose(k[0, 0], (x1 - x0) / 2, rtol=1e-5)
  np.testing.assert_allclose(k[1, 1], k[0, 0], rtol=1e-5)
  np.testing.assert_allclose(k[:2, 2], [(x1 - x0 - 1) / 2, (y1 - y0 - 1) / 2], atol=1e-4)
  # the dataset carries the mask (resized: inside where every native pixel is) and blanks ground truth outside it
  ds = build_dataset("folder", str(out), "train", 32, 48, (0, -1, 1), augment=False)
  item = ds[0]
  np.testing.assert_array_equal(item["fov_mask"][..., 0], image_io.resize_mask(mask[y0:y1, x0:x1], 32, 48))
  assert 0.5 < item["fov_mask"].mean() < 1.0


def test_a_mask_file_overrides_the_estimate_and_must_fit(tmp_path, capsys):
  frames, disc = trees.scope_frames()
  video = trees.write_lossless_video(str(tmp_path / "in" / "scope.avi"), frames)
  mine = np.zeros(disc.shape, bool)
  mine[10:80, 20:100] = True
  fov_mask.write(str(tmp_path / "mine.png"), mine)
  out = tmp_path / "out"
  assert cli.main(["prepare", "video", "--video", video, "--out", str(out), "--focal-px", "100", "--mask",
                   str(tmp_path / "mine.png"), "--crop"]) == 0
  np.testing.assert_array_equal(fov_mask.read(str(out / "mask.png")), np.ones((70, 80), bool))
  assert cv2.imread(str(out / "000003.png")).shape == (70, 80, 3)
  k_norm, _ = image_io.read_intrinsics_json(str(out / "intrinsics.json"))
  np.testing.assert_allclose(k_norm[0, 0] * 80, 100.0, rtol=1e-5)
  fov_mask.write(str(tmp_path / "small.png"), mine[::2, ::2])
  assert cli.main(["prepare", "video", "--video", video, "--out", str(tmp_path / "o2"), "--focal-px", "100",
                   "--mask", str(tmp_path / "small.png")]) == 2
  assert "small.png' is 64x48, but the frames are 128x96" in capsys.readouterr().err
  assert not (tmp_path / "o2").exists()


def _folder_with_ground_truth(tmp_path, frames=6):
  root = tmp_path / "frames"
  scope, disc = trees.scope_frames(frames, 32, 40, 18)
  for n in range(frames):
    image_io.write_rgb(str(root / f"f{n:02d}.png"), scope[n])
  trees.write_intrinsics(str(root / "intrinsics.json"), 40, 32)
  (root / "depth").mkdir()
  depth = np.full((32, 40), 50.0, np.float32)
  depth[::3] = 0.0                                  # sparse
  np.save(root / "depth" / "f01.npy", depth)
  cv2.imwrite(str(root / "depth" / "f03.png"), np.round(depth * 2 * 256).astype(np.uint16))
  poses = np.tile(np.eye(4, dtype=np.float32), (frames, 1, 1))
  poses[:, 0, 3] = np.arange(frames)
  np.save(root / "poses.npy", poses)
  return root, disc


def test_folder_ground_truth_depth_and_poses(tmp_path):
  root, disc = _folder_with_ground_truth(tmp_path)
  train = build_dataset("folder", str(root), "train", 16, 20, (0, -1, 1), augment=False)
  assert len(train) == 4 and "depth_gt" not in train[0]
  test = build_dataset("folder", str(root), "test", 16, 20, (0,), augment=False)
  assert [s.frame for s in test.samples] == [1, 3]      # the frames with a depth file
  fov = fov_mask.estimate((image_io.read_rgb(str(root / f"f{n:02d}.png")) for n in range(6)), "frames")
  for item, value in zip((test[0], test[1]), (50.0, 100.0)):
    expected = np.where(fov, np.full((32, 40), value), 0.0)
    expected[::3] = 0.0
    np.testing.assert_allclose(item["depth_gt"], expected)
  pairs = build_dataset("folder", str(root), "test", 16, 20, (0, 1), augment=False)
  np.testing.assert_allclose(pairs[0]["pose_gt"][:, 0, 3], [1, 2])
  np.save(root / "poses.npy", np.zeros((5, 4, 4)))
  with pytest.raises(ValueError, match=r"poses.npy': shape \(5, 4, 4\), expected .* \[6, 4, 4\]"):
    build_dataset("folder", str(root), "test", 16, 20, (0,), augment=False)


def test_the_mask_follows_a_flip_and_reaches_the_training_batches(tmp_path):
  from delightmono_jax.data import pipeline
  root = tmp_path / "frames"
  trees.make_folder(str(root), frames=6, height=16, width=20)
  mask = np.zeros((16, 20), bool)
  mask[2:14, 1:12] = True                                   # off-centre: its mirror image differs
  fov_mask.write(str(root / "mask.png"), mask)
  ds = build_dataset("folder", str(root), "train", 16, 20, (0, -1, 1), augment=True)
  plain = build_dataset("folder", str(root), "train", 16, 20, (0, -1, 1), augment=False)[0]
  flips = set()
  for seed in range(12):
    item = ds.sample(0, np.random.default_rng(seed))
    flipped = item["K"][0, 2] != plain["K"][0, 2]
    np.testing.assert_array_equal(item["fov_mask"][..., 0], mask[:, ::-1] if flipped else mask)
    flips.add(bool(flipped))
  assert flips == {True, False}
  batch = next(pipeline.train_iterator(ds, 2, seed=0))
  assert batch["fov_mask"].shape == (2, 16, 20, 1) and batch["fov_mask"].dtype == np.uint8
