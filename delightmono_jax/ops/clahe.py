"""CLAHE (contrast-limited adaptive histogram equalisation) as image enhancement: OpenCV's, on the lightness channel
of CIE Lab, so that only lightness changes and the chromaticity (a, b) is kept."""
import cv2
import numpy as np


def clahe(image: np.ndarray, clip_limit: float = 2.0, tiles: int = 8) -> np.ndarray:
  """uint8 RGB [H, W, 3] -> uint8 RGB [H, W, 3]: ``cv2.createCLAHE(clip_limit, (tiles, tiles))`` applied to L of
  the image's 8-bit Lab (``cv2.COLOR_RGB2LAB``), a and b kept."""
  if image.dtype != np.uint8 or image.ndim != 3 or image.shape[-1] != 3:
    raise ValueError(f"clahe: expected a uint8 RGB image [H, W, 3], got {image.dtype} {image.shape}")
  if clip_limit <= 0 or tiles < 1:
    raise ValueError(f"clahe: clip_limit must be > 0 and tiles >= 1, got {clip_limit} and {tiles}")
  lab = cv2.cvtColor(image, cv2.COLOR_RGB2LAB)
  lab[..., 0] = cv2.createCLAHE(clipLimit=float(clip_limit), tileGridSize=(int(tiles), int(tiles))).apply(
      np.ascontiguousarray(lab[..., 0]))
  return cv2.cvtColor(lab, cv2.COLOR_LAB2RGB)
