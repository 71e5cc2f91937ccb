"""Frames to predict on: a folder of images (one size, name order) or a video, read in batches by a thread."""
import contextlib
import os
import pathlib
import queue

import numpy as np

from delightmono_jax.data import image_io
from delightmono_jax.data import video as video_lib
from delightmono_jax.data.folder import list_frames, read_frames

END = object()   # what ``read_batches`` puts after the last batch


class FrameSource:
  """Frames of a folder (one size, name order) or a video, as (name, uint8 RGB [h, w, 3]); ``frame_hw`` is the
  first frame's size. A frame that cannot be read (a video frame its container announces but cannot decode, a
  folder's image that is corrupt or of another size) raises ValueError naming it, or with ``skip_bad`` is left out
  and described in ``skipped``."""

  def __init__(self, path: str, skip_bad: bool = False):
    self.path, self.skip_bad, self.skipped = path, skip_bad, []
    if not os.path.exists(path):
      raise FileNotFoundError(f"input {path!r} does not exist (expected a folder of frames or a video)")
    self.is_video = os.path.isfile(path)
    self.files = []
    if self.is_video:
      info = video_lib.probe(path, "input video")
      self.count, self.fps, self.frame_hw = info.count, info.fps, info.frame_hw
    else:
      self.files = list_frames(path)
      if not self.files:
        raise ValueError(f"input folder {path!r} holds no image (png, jpg, bmp, tif)")
      self.count, self.fps = len(self.files), video_lib.DEFAULT_FPS
      self.frame_hw = image_io.read_rgb(self.files[0]).shape[:2]

  @property
  def names(self) -> list[str]:
    """The name of every frame the input announces (a video's: its index as 6 digits)."""
    return [f"{i:06d}" for i in range(self.count)] if self.is_video else [pathlib.Path(f).stem for f in self.files]

  def _bad(self, message: str) -> None:
    if not self.skip_bad:
      raise ValueError(f"{message}; pass --skip-bad to leave such frames out (they are listed in predict.json)")
    self.skipped.append(message)

  def __iter__(self):
    if self.is_video:
      def unreadable(index, count):
        self._bad(f"input video {self.path!r}: frame {index} of {count} cannot be read")
      for index, frame in video_lib.frames(self.path, rgb=True, on_unreadable=unreadable, what="input video"):
        yield f"{index:06d}", frame
      return
    for file, image in read_frames(self.files, self.files[0], self._bad):
      yield pathlib.Path(file).stem, image


def read_batches(source: FrameSource, batch_size: int, height: int, width: int, out_queue, stop) -> None:
  """Reader thread: puts (names, frames as read, uint8 [b, height, width, 3] resized for the model) tuples, then
  ``END`` (or the exception, for the consumer to raise); returns, closing the input, soon after the event ``stop``
  is set, even while the queue is full."""
  def put(item) -> bool:
    while not stop.is_set():
      try:
        out_queue.put(item, timeout=0.05)
        return True
      except queue.Full:
        pass
    return False

  def batch(names, originals):
    return names, originals, np.stack([image_io.resize(f, height, width) for f in originals])

  try:
    names, originals = [], []
    with contextlib.closing(iter(source)) as frames:
      for name, image in frames:
        names.append(name)
        originals.append(image)
        if len(names) == batch_size:
          if not put(batch(names, originals)):
            return
          names, originals = [], []
    if names and not put(batch(names, originals)):
      return
    put(END)
  except Exception as e:  # handed to the consumer, which raises it
    put(e)
