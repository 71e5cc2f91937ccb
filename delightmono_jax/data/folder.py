"""A user's own frames: a folder of images or a video file (read with OpenCV), with an ``intrinsics.json``.

``intrinsics.json``: ``fx, fy, cx, cy`` normalised (row 0 / width, row 1 / height) and the ``width, height`` they
were measured at (``"normalized": false`` for pixels). Frames may be stored at another size of the same aspect
ratio. The folder's default intrinsics file is ``FOLDER/intrinsics.json``; a video's is ``intrinsics.json``
beside it. Every frame whose neighbours at ``frame_offsets`` exist is a sample (frame = 0-based rank in name
order, or the video frame index).
"""
import os

import cv2
import numpy as np

from delightmono_jax.data import image_io, intrinsics
from delightmono_jax.data import splits
from delightmono_jax.data.sequence import FrameSequenceDataset

IMAGE_EXTENSIONS = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff")


def list_frames(folder: str) -> list[str]:
  return sorted(os.path.join(folder, f) for f in os.listdir(folder) if f.lower().endswith(IMAGE_EXTENSIONS))


def video_frame_count(path: str) -> int:
  capture = cv2.VideoCapture(path)
  try:
    if not capture.isOpened():
      raise ValueError(f"video {path!r} cannot be opened by OpenCV")
    return int(capture.get(cv2.CAP_PROP_FRAME_COUNT))
  finally:
    capture.release()


def read_video_frame(path: str, index: int) -> np.ndarray:
  """Frame ``index`` (0-based) of a video as uint8 RGB."""
  capture = cv2.VideoCapture(path)
  try:
    capture.set(cv2.CAP_PROP_POS_FRAMES, index)
    ok, frame = capture.read()
  finally:
    capture.release()
  if not ok:
    raise ValueError(f"video {path!r}: frame {index} cannot be read")
  return cv2.cvtColor(frame, cv2.COLOR_BGR2RGB)


class FolderDataset(FrameSequenceDataset):

  def __init__(self, path: str, height: int, width: int, frame_offsets=(0, -1, 1), augment: bool = False,
               intrinsics_file: str | None = None, skip_bad: bool = False):
    if not os.path.exists(path):
      raise FileNotFoundError(f"frame folder or video {path!r} does not exist")
    self.path = path
    self.is_video = os.path.isfile(path)
    base = os.path.dirname(os.path.abspath(path)) if self.is_video else path
    self.intrinsics_file = intrinsics_file or os.path.join(base, "intrinsics.json")
    self.k_norm, self.measured_hw = image_io.read_intrinsics_json(self.intrinsics_file)
    self.files = [] if self.is_video else list_frames(path)
    count = video_frame_count(path) if self.is_video else len(self.files)
    if count == 0:
      raise ValueError(f"{path!r} holds no frames (images: {', '.join(IMAGE_EXTENSIONS)}, or a video file)")
    name = os.path.basename(os.path.normpath(path))
    samples = [splits.Sample(name, n, "l", path, n + 1, n)
               for n in splits.frames_with_neighbours(range(count), frame_offsets)]
    self._count = count
    super().__init__(samples, height, width, frame_offsets, augment, False, skip_bad)

  def frame_path(self, sequence, frame, side):
    return self.path if self.is_video else self.files[frame]

  def frame_exists(self, sequence, frame, side):
    return 0 <= frame < self._count and (self.is_video or os.path.isfile(self.files[frame]))

  def read_frame(self, sequence, frame, side, where):
    if self.is_video:
      return read_video_frame(self.path, frame)
    return image_io.read_rgb(self.files[frame], where)

  def reference_size(self, sequence):
    size = super().reference_size(sequence)
    mh, mw = self.measured_hw
    if not intrinsics.same_aspect(size, self.measured_hw):
      raise ValueError(f"{self.path!r}: frames are {size[0]}x{size[1]}, but intrinsics file "
                       f"{self.intrinsics_file!r} was measured at {mh}x{mw} (another aspect ratio: "
                       f"cropped frames need their own intrinsics)")
    return size

  def camera(self, sequence):
    return self.k_norm
