"""Camera intrinsics: normalised <-> pixels, resize, crop and horizontal flip.

Conventions (docs/conventions.md): pixel centres at integer coordinates 0..W-1; a dataset stores K normalised
at the resolution it was measured at (row 0 divided by W, row 1 by H), so ``K_px = K_norm * (W, H)`` there.

From that native pixel K, every image operation transforms K exactly:
  - resize by ``s = W'/W`` (cv2 resizes with half-pixel centres, area and bilinear alike): a point at column u
    lands at ``(u + 0.5) * s - 0.5``, so ``fx' = s fx`` and ``cx' = (cx + 0.5) s - 0.5`` (same for rows).
    Scaling the normalised K by the new size instead (``cx' = s cx``) is off by ``0.5 (s - 1)`` pixels.
  - crop at ``(x0, y0)``: ``cx' = cx - x0``, ``cy' = cy - y0``.
  - horizontal flip of a W-wide image: column u goes to ``W - 1 - u``; the mirrored scene (X -> -X) projects
    there with ``cx' = (W - 1) - cx`` and ``fx`` unchanged.
All functions take and return float32 ``[3, 3]`` pixel matrices (``[..., 3, 3]`` works too).
"""
import math

import numpy as np

# Normalised focal lengths between these bounds are horizontal fields of view of about 170 to 3 degrees.
FOCAL_RANGE = (0.05, 20.0)
PIXEL_ASPECT_RANGE = (0.5, 2.0)     # fx / fy in pixels: 1 for square pixels


def normalised_to_pixels(k_norm, height: int, width: int) -> np.ndarray:
  """``K_norm [.., 3, 3]`` (row 0 / W, row 1 / H) at a ``height x width`` image -> K in pixels there."""
  k = np.array(k_norm, dtype=np.float32)
  k[..., 0, :] *= width
  k[..., 1, :] *= height
  return k


def pixels_to_normalised(k_px, height: int, width: int) -> np.ndarray:
  k = np.array(k_px, dtype=np.float32)
  k[..., 0, :] /= width
  k[..., 1, :] /= height
  return k


def resize_intrinsics(k_px, from_hw, to_hw) -> np.ndarray:
  """K of an image resized from ``from_hw`` to ``to_hw`` (half-pixel centres, as cv2.resize)."""
  k = np.array(k_px, dtype=np.float32)
  for row, (old, new) in enumerate(zip(from_hw, to_hw)):
    s = new / old
    k[..., row, row] *= s
    k[..., row, 2] = (k[..., row, 2] + 0.5) * s - 0.5
  return k


def crop_intrinsics(k_px, x0: int, y0: int) -> np.ndarray:
  """K of ``image[y0:, x0:]``."""
  k = np.array(k_px, dtype=np.float32)
  k[..., 0, 2] -= x0
  k[..., 1, 2] -= y0
  return k


def flip_intrinsics(k_px, width: int) -> np.ndarray:
  """K of ``image[:, ::-1]`` for a ``width``-wide image (the scene mirrored, X -> -X)."""
  k = np.array(k_px, dtype=np.float32)
  k[..., 0, 2] = (width - 1) - k[..., 0, 2]
  return k


def matrix(fx: float, fy: float, cx: float, cy: float) -> np.ndarray:
  return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]], dtype=np.float32)


def plausibility_problem(fx: float, fy: float, cx: float, cy: float, height: int, width: int) -> str | None:
  """None for a plausible camera (normalised fx, fy, cx, cy measured at ``height x width``), else what is wrong."""
  values = {"fx": fx, "fy": fy, "cx": cx, "cy": cy, "width": width, "height": height}
  bad = [k for k, v in values.items() if not math.isfinite(v)]
  if bad:
    return f"{', '.join(bad)} must be finite numbers"
  if height <= 0 or width <= 0 or fx <= 0 or fy <= 0:
    return "fx, fy, width, height must be positive"
  low, high = FOCAL_RANGE
  if not (low < fx < high and low < fy < high):
    return (f"normalised fx={fx:g}, fy={fy:g} are implausible (expected {low:g}..{high:g}: fx is the focal length "
            "in pixels divided by the width; pass \"normalized\": false for pixels)")
  if not (0 <= cx <= 1 and 0 <= cy <= 1):
    return f"normalised cx={cx:g}, cy={cy:g} lie outside the image (expected 0..1)"
  aspect = (fx * width) / (fy * height)
  if not PIXEL_ASPECT_RANGE[0] <= aspect <= PIXEL_ASPECT_RANGE[1]:
    return (f"fx / fy in pixels is {aspect:.3g} (expected about 1 for square pixels): were fx and fy normalised by "
            f"another width x height than {width}x{height}?")
  return None


def same_aspect(frame_hw, measured_hw, tolerance: float = 0.01) -> bool:
  """Frames of ``frame_hw`` can use intrinsics measured at ``measured_hw`` (the same aspect ratio, 1% slack)."""
  (fh, fw), (mh, mw) = frame_hw, measured_hw
  return abs(fw / fh - mw / mh) <= tolerance * (mw / mh)
