import os

import numpy as np
import pytest

from tests import data_trees as trees
from delightmono_jax import cli
from delightmono_jax.data import build_dataset
from delightmono_jax.data import splits


def test_prepare_scared_extracts_left_frames_renames_8_9_and_exports_z(tmp_path):
  raw, out = str(tmp_path / "raw"), str(tmp_path / "out")
  trees.make_scared_raw(raw, dataset=1, keyframe=3, frames=4)   # a default test keyframe
  trees.make_scared_raw(raw, dataset=8, keyframe=0, frames=5)   # community name dataset8/keyframe1
  assert cli.main(["prepare", "scared", "--raw", raw, "--out", out, "--val-every", "0"]) == 0
  assert os.path.isfile(os.path.join(out, "dataset8/keyframe1/image_02/data/0000000001.png"))
  train = splits.read_split(splits.split_path(out, "train"))
  assert [(s.sequence, s.frame) for s in train] == [("dataset8/keyframe1", n) for n in (2, 3, 4)]
  test = splits.read_split(splits.split_path(out, "test"))
  assert [(s.sequence, s.frame) for s in test] == [("dataset1/keyframe3", n) for n in (1, 2, 3, 4)]
  gt = np.load(os.path.join(out, "splits", "gt_depths.npz"))["data"]
  assert gt.shape == (4, 16, 24)
  np.testing.assert_allclose(gt[:, 0, 0], [10, 11, 12, 13])      # image n <- scene_points{n-1}
  ds = build_dataset("scared", out, "test", 16, 24, (0,), augment=False)
  for i, s in enumerate(ds.samples):
    item = ds[i]
    assert abs(trees.decode(item["images"])[0][0] - trees.frame_code(s.frame)) <= 4   # left view, lossy mp4
    assert item["depth_gt"][0, 0] == 9 + s.frame


def test_prepare_scared_with_given_splits_checks_their_lines(tmp_path):
  raw, out, given = str(tmp_path / "raw"), str(tmp_path / "out"), str(tmp_path / "given")
  trees.make_scared_raw(raw, dataset=2, keyframe=1, frames=3)
  splits.write_split(os.path.join(given, "train_files.txt"), [("dataset2/keyframe1", 2, "l"),
                                                             ("dataset2/keyframe1", 9, "l")])
  with pytest.raises(FileNotFoundError, match=r"train_files.txt:2: frame 9"):
    cli.main(["--debug", "prepare", "scared", "--raw", raw, "--out", out, "--splits", given])
  assert not os.path.exists(out)              # a failed run leaves nothing that looks prepared
  assert cli.main(["prepare", "scared", "--raw", raw, "--out", out, "--splits", given, "--skip-bad"]) == 0
  assert [s.frame for s in splits.read_split(splits.split_path(out, "train"))] == [2]


def test_prepare_hamlyn_writes_the_layout_and_splits(tmp_path):
  raw, out = str(tmp_path / "raw"), str(tmp_path / "out")
  trees.make_hamlyn_raw(raw, sequences=(2,), frames=4, width=64)
  assert cli.main(["prepare", "hamlyn", "--raw", raw, "--out", out]) == 0
  assert [s.frame for s in splits.read_split(splits.split_path(out, "test"))] == [0, 1, 2, 3]
  assert [s.frame for s in splits.read_split(splits.split_path(out, "train"))] == [1, 2]
  ds = build_dataset("hamlyn", out, "train", 16, 32, (0, -1, 1), augment=False)
  assert [r for r, _ in trees.decode(ds[0]["images"])] == pytest.approx(
      [trees.frame_code(n) for n in (1, 0, 2)], abs=3)


@pytest.mark.parametrize("source", ["scared", "hamlyn"])
def test_prepare_refuses_a_folder_that_holds_an_earlier_tree_and_keeps_it(tmp_path, capsys, source):
  raw, out = str(tmp_path / "raw"), tmp_path / "out"
  if source == "scared":
    trees.make_scared_raw(raw, dataset=1, keyframe=3, frames=3)
  else:
    trees.make_hamlyn_raw(raw, sequences=(2,), frames=3, width=64)
  (out / "splits").mkdir(parents=True)
  (out / "splits" / "test_files.txt").write_text("an earlier split\n")
  assert cli.main(["prepare", source, "--raw", raw, "--out", str(out)]) == 2
  err = capsys.readouterr().err
  assert f"--out {str(out)!r} is not empty (1 entries, e.g. 'splits'); choose an empty folder" in err
  assert sorted(p.name for p in out.rglob("*")) == ["splits", "test_files.txt"]
  assert (out / "splits" / "test_files.txt").read_text() == "an earlier split\n"


def test_prepare_video_every_n(tmp_path, capsys):
  video = trees.make_video(str(tmp_path / "v" / "clip.avi"), frames=6)
  out = str(tmp_path / "out")
  assert cli.main(["prepare", "video", "--video", video, "--intrinsics", str(tmp_path / "v" / "intrinsics.json"),
                   "--out", out, "--every", "2"]) == 0
  assert "3 frame(s)" in capsys.readouterr().out
  ds = build_dataset("folder", out, "all", 16, 24, (0,), augment=False)
  assert len(ds) == 3
  for i, n in enumerate((0, 2, 4)):
    assert abs(trees.decode(ds[i]["images"])[0][0] - trees.frame_code(n)) <= 3
