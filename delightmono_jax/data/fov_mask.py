"""The field of view of a scope's video: the static part of the frame that images the scene.

Endoscopes and laparoscopes image a circle (often cut by the frame's top and bottom) inside a black border. The
mask is estimated from the frames: a pixel is outside when its brightest channel stays at or below ``DARK_LEVEL``
in all but ``BRIGHT_SHARE`` of them. That raw mask is cleaned to one connected region without holes (a dark patch
of tissue inside the view is not the border) and shrunk by ``MARGIN`` pixels, away from the rim's blur and
compression ringing. A mask file (any image OpenCV reads, white = inside, the frames' size) replaces the estimate;
``mask.png`` is the file a prepared folder keeps it in.
"""
import os
from typing import Iterable

import cv2
import numpy as np

from delightmono_jax.data import video as video_lib

MASK_FILE = "mask.png"
DARK_LEVEL = 20        # of 255, the brightest channel: the border of compressed video sits at 0-5
BRIGHT_SHARE = 0.1     # a pixel brighter than DARK_LEVEL in more than this share of the frames images the scene
MARGIN = 2             # pixels the cleaned mask is shrunk by
MIN_COVERAGE = 0.05    # below this share of the frame the estimate is refused: the video is too dark to tell
MAX_SAMPLES = 100      # frames read for an estimate, evenly spaced ...
MAX_SCANNED = 3000     # ... over a video's first frames at most (two minutes at 25 fps: the view is static)


def estimate(frames: Iterable[np.ndarray], source: str, dark_level: int = DARK_LEVEL,
             margin: int = MARGIN) -> np.ndarray:
  """uint8 RGB frames ``[H, W, 3]`` (one size) -> bool ``[H, W]``, True inside (see the module docstring).

  ``source`` names the frames in errors.
  """
  bright, count = None, 0
  for frame in frames:
    above = frame.max(axis=-1) > dark_level
    bright = above.astype(np.int32) if bright is None else bright + above
    count += 1
  if bright is None:
    raise ValueError(f"{source}: no frame to estimate the field of view from")
  raw = (bright > BRIGHT_SHARE * count).astype(np.uint8)
  # an opening drops specks of noise in the border (no closing: it would join an overlay next to the view)
  raw = cv2.morphologyEx(raw, cv2.MORPH_OPEN, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (5, 5)))
  mask = _fill_holes(_largest_region(raw))
  if margin:
    mask = cv2.erode(mask.astype(np.uint8), cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * margin + 1,) * 2),
                     borderType=cv2.BORDER_REPLICATE).astype(bool)
  if mask.mean() < MIN_COVERAGE:
    raise ValueError(f"{source}: no field of view found (only {100 * mask.mean():.1f}% of the frame is brighter than "
                     f"{dark_level}/255 in more than {100 * BRIGHT_SHARE:g}% of {count} frames); give a mask file "
                     "(white = imaged area, the frames' size)")
  return mask


def _largest_region(binary: np.ndarray) -> np.ndarray:
  count, labels, stats, _ = cv2.connectedComponentsWithStats(binary, connectivity=8)
  if count <= 1:
    return np.zeros(binary.shape, bool)
  return labels == 1 + int(np.argmax(stats[1:, cv2.CC_STAT_AREA]))


def _fill_holes(mask: np.ndarray) -> np.ndarray:
  """Background regions that do not touch the frame's edge become inside."""
  _, labels = cv2.connectedComponents((~mask).astype(np.uint8), connectivity=4)
  edge = np.unique(np.concatenate([labels[0], labels[-1], labels[:, 0], labels[:, -1]]))
  return mask | ~np.isin(labels, edge[edge > 0])


def evenly_spaced(count: int, samples: int = MAX_SAMPLES) -> list[int]:
  """Up to ``samples`` indices spread over ``range(count)``."""
  return sorted(set(np.linspace(0, count - 1, min(count, samples)).round().astype(int).tolist()))


def video_frames(path: str, samples: int = MAX_SAMPLES):
  """Up to ``samples`` frames of a video evenly spaced over its first ``MAX_SCANNED``, uint8 RGB, read in one pass
  (skipped frames are only grabbed, not decoded)."""
  count = min(max(video_lib.probe(path).count, 1), MAX_SCANNED)
  return (frame for _, frame in video_lib.frames(path, evenly_spaced(count, samples), rgb=True))


def read(path: str, frame_hw=None) -> np.ndarray:
  """A mask file -> bool ``[H, W]`` (True where brighter than half); ``frame_hw`` the size it must have."""
  if not os.path.isfile(path):
    raise FileNotFoundError(f"mask file {path!r} does not exist")
  image = cv2.imread(path, cv2.IMREAD_GRAYSCALE)
  if image is None:
    raise ValueError(f"mask file {path!r} cannot be decoded as an image")
  if frame_hw is not None and image.shape != tuple(frame_hw):
    raise ValueError(f"mask file {path!r} is {image.shape[1]}x{image.shape[0]}, but the frames are "
                     f"{frame_hw[1]}x{frame_hw[0]} (width x height); a mask has the frames' size")
  mask = image > 127
  if not mask.any():
    raise ValueError(f"mask file {path!r} is black everywhere (white marks the imaged area)")
  return mask


def write(path: str, mask: np.ndarray) -> None:
  if not cv2.imwrite(path, mask.astype(np.uint8) * 255):
    raise ValueError(f"cannot write mask file {path!r}")


def bounding_box(mask: np.ndarray) -> tuple[int, int, int, int]:
  """``(x0, y0, x1, y1)``, exclusive ends, of the mask's True pixels."""
  rows, cols = np.flatnonzero(mask.any(axis=1)), np.flatnonzero(mask.any(axis=0))
  return int(cols[0]), int(rows[0]), int(cols[-1]) + 1, int(rows[-1]) + 1


def describe(mask: np.ndarray) -> str:
  x0, y0, x1, y1 = bounding_box(mask)
  return (f"{100 * mask.mean():.1f}% of the {mask.shape[1]}x{mask.shape[0]} frame, bounding box x {x0}:{x1}, "
          f"y {y0}:{y1}")
