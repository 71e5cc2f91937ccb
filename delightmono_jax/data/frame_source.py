"""Frames to predict on: a folder of images (one size, name order) or a video, read in batches by a thread."""
import os
import pathlib

import numpy as np

from delightmono_jax.data import image_io
from delightmono_jax.data import video as video_lib
from delightmono_jax.data.folder import list_frames, read_frames

END = object()   # what ``read_batches`` puts after the last batch


class FrameSource:
  """Frames of a folder (one size, name order) or a video, as (name, uint8 RGB [h, w, 3]); ``frame_hw`` is the
  first frame's size."""

  def __init__(self, path: str):
    self.path = path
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

  def __iter__(self):
    if self.is_video:
      for index, frame in video_lib.frames(self.path, rgb=True, what="input video"):
        yield f"{index:06d}", frame
      return
    for file, image in zip(self.files, read_frames(self.files, self.files[0])):
      yield pathlib.Path(file).stem, image


def read_batches(source: FrameSource, batch_size: int, height: int, width: int, out_queue) -> None:
  """Reader thread: puts (names, frames as read, uint8 [b, height, width, 3] resized for the model) tuples, then
  ``END`` (or the exception, for the consumer to raise)."""
  try:
    names, originals = [], []
    for name, image in source:
      names.append(name)
      originals.append(image)
      if len(names) == batch_size:
        out_queue.put((names, originals, np.stack([image_io.resize(f, height, width) for f in originals])))
        names, originals = [], []
    if names:
      out_queue.put((names, originals, np.stack([image_io.resize(f, height, width) for f in originals])))
    out_queue.put(END)
  except Exception as e:  # handed to the consumer, which raises it
    out_queue.put(e)
