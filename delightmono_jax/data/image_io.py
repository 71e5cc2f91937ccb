"""Reading frames, depth maps and intrinsics files, with errors that name the file."""
import json
import math
import os
import threading
import zipfile

import cv2
import numpy as np

from delightmono_jax.data import intrinsics

_INTRINSICS_FIELDS = ("fx", "fy", "cx", "cy", "width", "height")
DEPTH_PNG_SCALE = 256.0   # 16-bit depth PNGs hold round(256 * depth), 0 = invalid
DEPTH_EXTENSIONS = (".npy", ".png")


def read_rgb(path: str, where: str = "") -> np.ndarray:
  """PNG/JPG -> uint8 ``[H, W, 3]`` RGB. ``where`` (``split:line``) is added to the error message."""
  suffix = f" (named by {where})" if where else ""
  if not os.path.isfile(path):
    raise FileNotFoundError(f"frame {path!r} does not exist{suffix}")
  image = cv2.imread(path, cv2.IMREAD_COLOR)
  if image is None:
    raise ValueError(f"frame {path!r} cannot be decoded as an image{suffix}")
  return cv2.cvtColor(image, cv2.COLOR_BGR2RGB)


def write_image(path, image: np.ndarray) -> None:
  """``cv2.imwrite`` of a BGR or grey image that raises, naming the file, instead of returning False (a full disk,
  a missing folder)."""
  if not cv2.imwrite(str(path), np.ascontiguousarray(image)):
    raise ValueError(f"cannot write image {str(path)!r}")


def write_rgb(path: str, image: np.ndarray) -> None:
  """uint8 ``[H, W, 3]`` RGB -> PNG/JPG (cv2 stores BGR)."""
  os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
  write_image(path, cv2.cvtColor(np.ascontiguousarray(image), cv2.COLOR_RGB2BGR))


def read_depth_png(path: str, scale: float = 1.0) -> np.ndarray:
  """16-bit PNG -> float32 ``[H, W]`` depth = value / scale (0 = invalid)."""
  if not os.path.isfile(path):
    raise FileNotFoundError(f"depth map {path!r} does not exist")
  depth = cv2.imread(path, cv2.IMREAD_UNCHANGED)
  if depth is None or depth.ndim != 2:
    raise ValueError(f"depth map {path!r} is not a single-channel image")
  return depth.astype(np.float32) / scale


def depth_to_png(depth) -> np.ndarray:
  """depth ``[H, W(, 1)]`` -> uint16 ``[H, W]`` ``round(DEPTH_PNG_SCALE * depth)``; 0 where the depth is invalid
  (non-finite or <= 0) or beyond the format's range (65535 / 256 = 255.996 units), so that no decoded value is a
  clipped one. The one encoder of the project's 16-bit depth PNGs (synthetic ground truth and predictions)."""
  depth = np.asarray(depth, np.float64).reshape(np.shape(depth)[:2])
  scaled = np.round(np.where(np.isfinite(depth), depth, 0.0) * DEPTH_PNG_SCALE)
  return np.where((scaled > 0) & (scaled <= 65535), scaled, 0).astype(np.uint16)


def read_depth_file(stem: str) -> np.ndarray:
  """A per-frame depth map ``STEM.npy`` (float, any unit) or ``STEM.png`` (uint16 at ``DEPTH_PNG_SCALE`` per unit)
  -> float32 ``[H, W]`` with every invalid value (0, negative, NaN, inf) as 0; sparse maps are fine."""
  if os.path.isfile(stem + ".npy"):
    depth = read_npy(stem + ".npy", "ground-truth depth")
    if depth.ndim != 2 or depth.dtype.kind not in "fiu":
      raise ValueError(f"ground-truth depth {stem + '.npy'!r} has shape {depth.shape} and dtype {depth.dtype}, "
                       "expected a 2-D array of numbers [H, W]")
  elif os.path.isfile(stem + ".png"):
    depth = read_depth_png(stem + ".png", DEPTH_PNG_SCALE)
  else:
    raise FileNotFoundError(f"ground-truth depth {stem + '.npy'!r} (or .png) does not exist")
  depth = depth.astype(np.float32)
  return np.where(np.isfinite(depth) & (depth > 0), depth, 0.0).astype(np.float32)


# CPython 3.11 before 3.11.8 can fail ast parsing when threads parse at the same time ("SystemError: AST constructor
# recursion depth mismatch", cpython#106905), and numpy parses every .npy header with ast.literal_eval; the loaders
# read from several threads, so every array file is read under this lock (headers are tiny, the wait is short).
_NUMPY_READ_LOCK = threading.Lock()


def read_npy(path: str, what: str = "array file", mmap_mode=None) -> np.ndarray:
  """A ``.npy`` file (no pickles); a missing or unreadable one raises naming it."""
  if not os.path.isfile(path):
    raise FileNotFoundError(f"{what} {path!r} does not exist")
  try:
    with _NUMPY_READ_LOCK:
      return np.load(path, allow_pickle=False, mmap_mode=mmap_mode)
  except (OSError, ValueError, EOFError) as e:
    raise ValueError(f"{what} {path!r} cannot be read as a .npy array ({e})") from e


def read_npz(path: str, keys, what: str = "array file") -> dict:
  """The arrays ``keys`` of a ``.npz`` file; a missing, unreadable or incomplete one raises naming it."""
  if not os.path.isfile(path):
    raise FileNotFoundError(f"{what} {path!r} does not exist")
  try:
    with _NUMPY_READ_LOCK, np.load(path, allow_pickle=False) as data:
      missing = [k for k in keys if k not in data.files]
      if missing:
        raise ValueError(f"{what} {path!r} has no key {missing[0]!r} (keys: {', '.join(data.files) or 'none'})")
      return {k: data[k] for k in keys}
  except (OSError, EOFError, zipfile.BadZipFile) as e:
    raise ValueError(f"{what} {path!r} cannot be read as a .npz archive ({e})") from e


def read_scene_points_z(path: str) -> np.ndarray:
  """SCARED ``scene_points*.tiff`` (3 float channels X, Y, Z in mm, left view on top of the right one) ->
  float32 ``[H/2, W]`` Z of the left view. cv2 returns the channels reversed (BGR order), so Z is channel 0."""
  if not os.path.isfile(path):
    raise FileNotFoundError(f"ground-truth file {path!r} does not exist")
  points = cv2.imread(path, cv2.IMREAD_UNCHANGED)
  if points is None or points.ndim != 3 or points.shape[2] != 3:
    raise ValueError(f"ground-truth file {path!r} is not a 3-channel scene_points TIFF")
  z = points[: points.shape[0] // 2, :, 0].astype(np.float32)
  return np.nan_to_num(z, nan=0.0, posinf=0.0, neginf=0.0)


def resize(image: np.ndarray, height: int, width: int) -> np.ndarray:
  """Area interpolation when shrinking, bilinear when enlarging; identity at the same size."""
  h, w = image.shape[:2]
  if (h, w) == (height, width):
    return image
  interpolation = cv2.INTER_AREA if height <= h and width <= w else cv2.INTER_LINEAR
  return cv2.resize(image, (width, height), interpolation=interpolation)


def resize_bilinear(x: np.ndarray, height: int, width: int) -> np.ndarray:
  """A map ``[h, w]`` or ``[h, w, C]`` -> ``[height, width(, C)]`` by bilinear interpolation (half-pixel centres),
  the way model outputs go back to a frame's size (Monodepth2's ``test_simple.py``); identity at the same size."""
  if x.shape[:2] == (height, width):
    return x
  return cv2.resize(x, (width, height), interpolation=cv2.INTER_LINEAR).reshape((height, width) + x.shape[2:])


def resize_mask(mask: np.ndarray, height: int, width: int) -> np.ndarray:
  """bool ``[h, w]`` -> bool ``[height, width]``: a pixel is inside where every pixel under it was (area
  interpolation when shrinking, nearest when enlarging)."""
  h, w = mask.shape
  if (h, w) == (height, width):
    return mask
  interpolation = cv2.INTER_AREA if height <= h and width <= w else cv2.INTER_NEAREST
  return cv2.resize(mask.astype(np.uint8) * 255, (width, height), interpolation=interpolation) == 255


def read_intrinsics_json(path: str):
  """``intrinsics.json`` -> (K normalised float32 [3, 3], (height, width) it was measured at).

  Fields: ``fx, fy, cx, cy`` normalised (row 0 / width, row 1 / height) and ``width, height`` in pixels;
  ``"normalized": false`` means fx..cy are pixels at width x height instead.
  """
  if not os.path.isfile(path):
    raise FileNotFoundError(f"intrinsics file {path!r} does not exist")
  try:
    with open(path) as f:
      data = json.load(f)
  except json.JSONDecodeError as e:
    raise ValueError(f"intrinsics file {path!r}: not valid JSON (line {e.lineno}: {e.msg})") from e
  missing = [k for k in _INTRINSICS_FIELDS if k not in data] if isinstance(data, dict) else _INTRINSICS_FIELDS
  if missing:
    raise ValueError(f"intrinsics file {path!r}: missing field(s) {', '.join(missing)}; expected "
                     f"{{\"fx\", \"fy\", \"cx\", \"cy\"}} (normalised by width/height) and \"width\", \"height\"")
  for key in _INTRINSICS_FIELDS:
    if isinstance(data[key], bool) or not isinstance(data[key], (int, float)):
      raise ValueError(f"intrinsics file {path!r}: field {key!r} must be a number, got {data[key]!r}")
  for key in ("width", "height"):
    if not (math.isfinite(data[key]) and data[key] > 0 and float(data[key]).is_integer()):
      raise ValueError(f"intrinsics file {path!r}: field {key!r} must be a whole number of pixels > 0, got "
                       f"{data[key]!r}")
  if not isinstance(data.get("normalized", True), bool):
    raise ValueError(f"intrinsics file {path!r}: field 'normalized' must be true or false, got {data['normalized']!r}")
  values = {k: float(data[k]) for k in _INTRINSICS_FIELDS}
  height, width = int(values["height"]), int(values["width"])
  k = intrinsics.matrix(values["fx"], values["fy"], values["cx"], values["cy"])
  if data.get("normalized", True) is False:
    k = intrinsics.pixels_to_normalised(k, height, width)
  problem = intrinsics.plausibility_problem(float(k[0, 0]), float(k[1, 1]), float(k[0, 2]), float(k[1, 2]), height,
                                            width)
  if problem:
    raise ValueError(f"intrinsics file {path!r}: {problem}; got {data}")
  return k, (height, width)


def write_intrinsics_json(path: str, k_norm: np.ndarray, height: int, width: int, **extra) -> None:
  os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
  data = {"fx": float(k_norm[0, 0]), "fy": float(k_norm[1, 1]), "cx": float(k_norm[0, 2]),
          "cy": float(k_norm[1, 2]), "width": int(width), "height": int(height), **extra}
  with open(path, "w") as f:
    json.dump(data, f, indent=2)
