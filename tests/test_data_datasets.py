import json
import os

import numpy as np
import pytest

from tests import data_trees as trees
from delightmono_jax.data import build_dataset
from delightmono_jax.data import image_io
from delightmono_jax.data import intrinsics
from delightmono_jax.data import splits


def test_split_files_round_trip_and_tolerate_spaces(tmp_path):
  path = tmp_path / "x_files.txt"
  path.write_text("dataset1/keyframe3\t242\tl\n\n# comment\ndataset7/keyframe4      1446\tl\nseq 3\n")
  samples = splits.read_split(str(path))
  assert [(s.sequence, s.frame, s.side, s.line, s.position) for s in samples] == [
      ("dataset1/keyframe3", 242, "l", 1, 0), ("dataset7/keyframe4", 1446, "l", 4, 1), ("seq", 3, "l", 5, 2)]
  splits.write_split(str(tmp_path / "y.txt"), samples)
  assert [(s.sequence, s.frame) for s in splits.read_split(str(tmp_path / "y.txt"))] == [
      (s.sequence, s.frame) for s in samples]


def test_numbering_rules():
  assert splits.scared_image_name(1) == "0000000001.png"
  assert splits.scared_gt_name(1) == "scene_points000000.tiff"
  assert splits.scared_frame_from_video_index(0) == 1
  assert splits.scared_sequence_name(8, 0) == "dataset8/keyframe1"
  assert splits.scared_sequence_name(3, 2) == "dataset3/keyframe2"
  assert splits.hamlyn_sequence_number("rectified14") == 14


def test_malformed_split_line_names_file_and_line(tmp_path):
  path = tmp_path / "bad_files.txt"
  path.write_text("seq_000\t1\tl\nseq_000\tone\tl\n")
  with pytest.raises(ValueError, match=r"bad_files.txt:2:"):
    splits.read_split(str(path))


def test_synthetic_items_have_the_right_frames_k_and_ground_truth(tmp_path):
  root = trees.make_synthetic(str(tmp_path))
  ds = build_dataset("synthetic", root, "val", 16, 20, (0, -1, 1), augment=False)
  assert len(ds) == 4
  item = ds[2]                                    # split line 3: seq_001 frame 3
  assert trees.decode(item["images"]) == [(trees.frame_code(3), 1), (trees.frame_code(2), 1),
                                          (trees.frame_code(4), 1)]
  np.testing.assert_array_equal(item["images"], item["images_aug"])
  assert item["images"].shape == (3, 16, 20, 3) and item["images"].dtype == np.float32
  np.testing.assert_allclose(item["K"], intrinsics.resize_intrinsics(
      intrinsics.normalised_to_pixels(intrinsics.matrix(0.8, 1.0, 0.5, 0.5), 32, 40), (32, 40), (16, 20)))
  np.testing.assert_allclose(item["K"][:2, :], [[16, 0, 9.75], [0, 16, 7.75]])
  assert item["depth_gt"].shape == (32, 40) and item["depth_gt"][0, 0] == 53.0
  assert item["albedo_gt"].shape == (16, 20, 3) and item["illumination_gt"].shape == (16, 20)
  np.testing.assert_allclose(item["pose_gt"][:, 0, 3], [3, 2, 4])
  train = build_dataset("synthetic", root, "train", 16, 20, (0, -1, 1), augment=False)
  assert "depth_gt" not in train[0]               # no ground truth loaded for training by default


def test_k_scales_with_resize(tmp_path):
  root = trees.make_synthetic(str(tmp_path))
  k32 = build_dataset("synthetic", root, "val", 32, 40, (0,))[0]["K"]
  k8 = build_dataset("synthetic", root, "val", 8, 10, (0,))[0]["K"]
  np.testing.assert_allclose(k32[:2, :], [[32, 0, 20], [0, 32, 16]])  # native: row 0 * W
  np.testing.assert_allclose(k8, intrinsics.resize_intrinsics(k32, (32, 40), (8, 10)))


def test_flip_mirrors_images_k_and_ground_truth(tmp_path):
  root = str(tmp_path)
  for n in range(3):
    image = np.random.default_rng(n).integers(0, 255, (8, 10, 3), dtype=np.uint8)
    trees.write_rgb(os.path.join(root, f"{n}.png"), image)
  trees.write_intrinsics(os.path.join(root, "intrinsics.json"), 10, 8)
  ds = build_dataset("folder", root, "all", 8, 10, (0, -1, 1), augment=True)
  plain = ds.sample(0)
  flipped = [ds.sample(0, np.random.default_rng(s)) for s in range(20)]
  flipped = [f for f in flipped if f["K"][0, 2] != plain["K"][0, 2]]
  assert flipped
  np.testing.assert_allclose(flipped[0]["images"], plain["images"][:, :, ::-1])
  np.testing.assert_allclose(flipped[0]["K"][0, 2], 9 - plain["K"][0, 2])


def test_jitter_is_shared_by_the_frames_of_a_sample_and_losses_see_unjittered(tmp_path):
  root = str(tmp_path)
  image = np.random.default_rng(0).integers(0, 255, (8, 10, 3), dtype=np.uint8)
  for n in range(3):
    trees.write_rgb(os.path.join(root, f"{n}.png"), image)   # identical frames
  trees.write_intrinsics(os.path.join(root, "intrinsics.json"), 10, 8)
  ds = build_dataset("folder", root, "all", 8, 10, (0, -1, 1), augment=True)
  jittered = 0
  for seed in range(12):
    item = ds.sample(0, np.random.default_rng(seed))
    base = image / 255.0 if item["K"][0, 2] == ds.sample(0)["K"][0, 2] else image[:, ::-1] / 255.0
    for f in range(3):
      np.testing.assert_allclose(item["images"][f], base, atol=1e-6)
      np.testing.assert_array_equal(item["images_aug"][f], item["images_aug"][0])
    jittered += not np.allclose(item["images_aug"], item["images"])
  assert jittered >= 2


def test_scared_items_and_ground_truth_in_split_order(tmp_path):
  root = trees.make_scared_prepared(str(tmp_path))
  ds = build_dataset("scared", root, "test", 16, 20, (0, -1, 1), augment=False)
  item = ds[0]                                     # line 1: frame 3 (1-based image names)
  assert trees.decode(item["images"]) == [(trees.frame_code(n), 1) for n in (3, 2, 4)]
  assert item["depth_gt"][0, 0] == 103.0 and ds[1]["depth_gt"][0, 0] == 102.0
  np.testing.assert_allclose(item["K"], intrinsics.resize_intrinsics(
      intrinsics.normalised_to_pixels([[0.82, 0, 0.5], [0, 1.02, 0.5], [0, 0, 1]], 32, 40), (32, 40), (16, 20)))


def test_missing_frame_names_file_line_and_frame_or_is_skipped_and_counted(tmp_path):
  root = trees.make_scared_prepared(str(tmp_path))
  os.remove(os.path.join(root, "dataset1/keyframe1/image_02/data", splits.scared_image_name(5)))
  with pytest.raises(FileNotFoundError, match=r"test_files.txt:3: frame .*0000000005.png"):
    build_dataset("scared", root, "test", 16, 20, (0, -1, 1), augment=False)
  ds = build_dataset("scared", root, "test", 16, 20, (0, -1, 1), augment=False, skip_bad=True)
  assert len(ds) == 2 and len(ds.skipped) == 1 and "test_files.txt:3" in ds.skipped[0]
  assert ds[1]["depth_gt"][0, 0] == 102.0          # gt rows still follow the file's lines


def test_frame_of_another_size_or_unreadable_names_file_and_line(tmp_path):
  root = trees.make_scared_prepared(str(tmp_path))
  folder = os.path.join(root, "dataset1/keyframe1/image_02/data")
  trees.write_rgb(os.path.join(folder, splits.scared_image_name(4)), trees.frame_image(1, 4, 20, 40))
  ds = build_dataset("scared", root, "test", 16, 20, (0, -1, 1), augment=False)
  with pytest.raises(ValueError, match=r"test_files.txt:1: frame .*0000000004.png' is 20x40.* 32x40"):
    ds[0]
  with open(os.path.join(folder, splits.scared_image_name(2)), "wb") as f:
    f.write(b"not a png")
  with pytest.raises(ValueError, match=r"0000000002.png' cannot be decoded .*test_files.txt:2"):
    ds[1]


def test_intrinsics_file_without_fields_names_the_file(tmp_path):
  root = trees.make_folder(str(tmp_path))
  with open(os.path.join(root, "intrinsics.json"), "w") as f:
    json.dump({"fx": 0.8, "fy": 1.0, "width": 40}, f)
  with pytest.raises(ValueError, match=r"intrinsics.json.*missing field\(s\) cx, cy, height"):
    build_dataset("folder", root, "all", 16, 20, (0, -1, 1), augment=False)


def test_hamlyn_crops_long_sequences_and_shifts_k(tmp_path):
  raw = trees.make_hamlyn_raw(str(tmp_path / "raw"))
  from delightmono_jax.data import prepare
  prepare.prepare_hamlyn(raw, str(tmp_path / "out"))
  ds = build_dataset("hamlyn", str(tmp_path / "out"), "test", 16, 41, (0,), augment=False)
  by_seq = {s.sequence: i for i, s in enumerate(ds.samples)}
  short, long = ds[by_seq["rectified01"]], ds[by_seq["rectified14"]]
  assert short["depth_gt"].shape == (32, 720) and long["depth_gt"].shape == (32, 410)
  assert long["depth_gt"][0, 0] == 180 and long["depth_gt"][0, -1] == 589
  k_native = intrinsics.matrix(400.0, 400.0, 360.0, 16.0)
  np.testing.assert_allclose(long["K"], intrinsics.resize_intrinsics(
      intrinsics.crop_intrinsics(k_native, 180, 0), (32, 410), (16, 41)), rtol=1e-5)
  np.testing.assert_allclose(short["K"], intrinsics.resize_intrinsics(k_native, (32, 720), (16, 41)), rtol=1e-5)
  # The crop keeps the image's columns 180:590 (blue encodes the column).
  assert abs(long["images"][0, 0, 0, 2] * 255 - np.linspace(0, 255, 720)[180:190].mean()) < 4


def test_folder_and_video_items_by_content(tmp_path):
  folder = trees.make_folder(str(tmp_path / "frames"))
  ds = build_dataset("folder", folder, "all", 16, 20, (0, -1, 1), augment=False)
  assert len(ds) == 3 and trees.decode(ds[0]["images"]) == [(trees.frame_code(n), 3) for n in (1, 0, 2)]
  video = trees.make_video(str(tmp_path / "video" / "clip.avi"))
  vs = build_dataset("folder", video, "all", 16, 24, (0, -1, 1), augment=False)
  assert len(vs) == 3
  decoded = trees.decode(vs[1]["images"])
  for (red, green), n in zip(decoded, (2, 1, 3)):    # MJPG is lossy: a few levels off
    assert abs(red - trees.frame_code(n)) <= 3 and abs(green - 4) <= 3


def test_folder_rejects_intrinsics_of_another_aspect_ratio(tmp_path):
  folder = trees.make_folder(str(tmp_path))
  trees.write_intrinsics(os.path.join(folder, "intrinsics.json"), 40, 40)
  ds = build_dataset("folder", folder, "all", 16, 20, (0, -1, 1), augment=False)
  with pytest.raises(ValueError, match="aspect ratio"):
    ds[0]


def test_image_io_errors_name_the_file(tmp_path):
  with pytest.raises(FileNotFoundError, match="nope.png"):
    image_io.read_rgb(str(tmp_path / "nope.png"))
  assert image_io.resize(np.zeros((8, 10, 3), np.uint8), 4, 5).shape == (4, 5, 3)


def test_build_dataset_rejects_unknown_kind():
  with pytest.raises(ValueError, match="kitti"):
    build_dataset("kitti", "/x", "train", 8, 8)
  with pytest.raises(ValueError, match="path is empty"):
    build_dataset("synthetic", "", "train", 8, 8)
