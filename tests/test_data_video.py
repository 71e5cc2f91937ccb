"""The one video reader: every frame, chosen frames, one frame, and the errors that name the file."""
import numpy as np
import pytest

from delightmono_jax.data import video as video_lib
from tests.data_trees import scope_frames, write_lossless_video


@pytest.fixture(scope="module")
def clip(tmp_path_factory):
  frames, _ = scope_frames(frames=7, height=24, width=32)
  return write_lossless_video(str(tmp_path_factory.mktemp("video") / "clip.avi"), frames), frames


def test_probe_reports_count_rate_and_size(clip):
  path, frames = clip
  info = video_lib.probe(path)
  assert (info.count, info.fps, info.frame_hw) == (7, 10.0, (24, 32))


def test_frames_in_order_rgb_and_chosen_ones_only(clip):
  path, frames = clip
  every = list(video_lib.frames(path, rgb=True))
  assert [i for i, _ in every] == list(range(7))
  np.testing.assert_array_equal(np.stack([f for _, f in every]), frames)          # lossless, RGB order
  bgr = dict(video_lib.frames(path, wanted=[5, 1]))
  assert sorted(bgr) == [1, 5]
  np.testing.assert_array_equal(bgr[5], frames[5][..., ::-1])
  np.testing.assert_array_equal(video_lib.read_frame(path, 3), frames[3])
  assert list(video_lib.frames(path, wanted=[])) == []


def test_an_unreadable_frame_past_the_end_is_not_reported(clip):
  path, _ = clip
  seen = []
  assert len(list(video_lib.frames(path, on_unreadable=lambda i, n: seen.append(i)))) == 7
  assert seen == []


def test_errors_name_the_file(tmp_path):
  with pytest.raises(FileNotFoundError, match="video .*missing.avi' does not exist"):
    video_lib.probe(str(tmp_path / "missing.avi"))
  junk = tmp_path / "junk.mp4"
  junk.write_bytes(b"not a video at all" * 10)
  with pytest.raises(ValueError, match="--input video .*junk.mp4' cannot be opened"):
    video_lib.probe(str(junk), "--input video")
  with pytest.raises(ValueError, match="junk.mp4"):
    list(video_lib.frames(str(junk)))
