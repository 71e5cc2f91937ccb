"""Reading videos with OpenCV: the one place that opens a capture, with errors that name the file.

Frames come out as OpenCV decodes them (BGR uint8 ``[H, W, 3]``) unless ``rgb=True``; indices count from 0.
"""
import dataclasses
import os
from typing import Callable, Iterator

import cv2
import numpy as np

DEFAULT_FPS = 10.0   # when a container does not say


@dataclasses.dataclass(frozen=True)
class VideoInfo:
  count: int              # frames the container announces (0 when it does not say)
  fps: float
  frame_hw: tuple[int, int]


def _open(path: str, what: str) -> cv2.VideoCapture:
  if not os.path.isfile(path):
    raise FileNotFoundError(f"{what} {path!r} does not exist")
  capture = cv2.VideoCapture(path)
  if not capture.isOpened():
    capture.release()
    raise ValueError(f"{what} {path!r} cannot be opened by OpenCV (unsupported or corrupt file)")
  return capture


def probe(path: str, what: str = "video") -> VideoInfo:
  """Frame count, frame rate and frame size, from the container and the first frame (which must decode)."""
  capture = _open(path, what)
  try:
    count = max(int(capture.get(cv2.CAP_PROP_FRAME_COUNT)), 0)
    fps = capture.get(cv2.CAP_PROP_FPS) or DEFAULT_FPS
    ok, first = capture.read()
  finally:
    capture.release()
  if not ok:
    raise ValueError(f"{what} {path!r}: its first frame cannot be decoded")
  return VideoInfo(count, float(fps), first.shape[:2])


def frames(path: str, wanted=None, rgb: bool = False, on_unreadable: Callable[[int, int], None] | None = None,
           what: str = "video") -> Iterator[tuple[int, np.ndarray]]:
  """``(index, frame)`` in order, of every frame or of the indices in ``wanted`` (the others are only grabbed, not
  decoded). A frame that fails to decode ends the video, unless ``on_unreadable(index, count)`` is given: then it is
  called for every frame the container announces but cannot deliver, and reading goes on after it."""
  wanted = None if wanted is None else set(wanted)
  last = None if wanted is None else max(wanted, default=-1)
  capture = _open(path, what)
  count = max(int(capture.get(cv2.CAP_PROP_FRAME_COUNT)), 0)
  index = 0
  try:
    while last is None or index <= last:
      keep = wanted is None or index in wanted
      ok = capture.grab()
      if ok and keep:
        ok, frame = capture.retrieve()
      if not ok:
        if on_unreadable is None or index >= count:
          return
        on_unreadable(index, count)
        index += 1
        capture.set(cv2.CAP_PROP_POS_FRAMES, index)
        continue
      if keep:
        yield index, cv2.cvtColor(frame, cv2.COLOR_BGR2RGB) if rgb else frame
      index += 1
  finally:
    capture.release()


def read_frame(path: str, index: int, what: str = "video") -> np.ndarray:
  """Frame ``index`` of a video as uint8 RGB (seeks there)."""
  capture = _open(path, what)
  try:
    capture.set(cv2.CAP_PROP_POS_FRAMES, index)
    ok, frame = capture.read()
  finally:
    capture.release()
  if not ok:
    raise ValueError(f"{what} {path!r}: frame {index} cannot be read")
  return cv2.cvtColor(frame, cv2.COLOR_BGR2RGB)
