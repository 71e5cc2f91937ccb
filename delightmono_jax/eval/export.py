"""Files out of a prediction: point clouds, depth images, maps, and score reports.

Formats (documented here because users read these files with other tools):
- depth PNG: uint16, ``round(DEPTH_PNG_SCALE * depth)`` (256 per unit, as the synthetic data's ``depth_png``; in
  mm when the depth is in mm), 0 = invalid and beyond 65535 / 256 = 255.996 units (``image_io.depth_to_png``;
  the ``.npy`` keeps every depth).
- colour depth PNG: the disparity (1/depth) normalised per frame from its minimum to its 95th percentile
  (Monodepth2's ``test_simple.py``), clipped, through OpenCV's ``COLORMAP_MAGMA``: near is bright yellow, far is
  black; invalid pixels (outside the field of view) are black too.
- montage PNG: the input, the colour depth, R and L (those computed) side by side, scaled down to at most
  ``MONTAGE_MAX_WIDTH`` pixels wide.
- reflectance PNG: R in [0, 1] as 8-bit RGB; illumination PNG: the light field L in (0, 1] as 8-bit grey
  (``round(255 L)``, not normalised, so frames compare).
- ``.ply``: x y z float32 in the camera frame (x right, y down, z forward, depth units) and r g b uint8,
  binary little-endian or ascii.
- reports: JSON, and CSV whose metric columns follow the paper: abs_rel, sq_rel, rmse, rmse_log, a1, a2, a3.
"""
import csv
import io
import json
import os
import pathlib
import secrets

import cv2
import numpy as np

from delightmono_jax.ops import geometry
from delightmono_jax.ops.metrics import METRIC_NAMES

COLORMAP = cv2.COLORMAP_MAGMA
MONTAGE_MAX_WIDTH = 1920


def depth_to_points(depth, K) -> np.ndarray:
  """depth [H, W] or [H, W, 1], K [3, 3] pixels -> camera-frame points [H, W, 3] (``ops.geometry.backproject``)."""
  depth = np.asarray(depth, np.float32).reshape(np.shape(depth)[:2] + (1,))
  inv_K = np.linalg.inv(np.asarray(K, np.float64)).astype(np.float32)
  return np.asarray(geometry.backproject(depth[None], inv_K[None]))[0]


def write_ply(path, points, colors=None, binary: bool = True) -> None:
  """points [..., 3] float, colors [..., 3] uint8 RGB (optional) -> a .ply file (non-finite points dropped)."""
  points = np.asarray(points, np.float32).reshape(-1, 3)
  colors = None if colors is None else np.asarray(colors, np.uint8).reshape(-1, 3)
  if colors is not None and len(colors) != len(points):
    raise ValueError(f"{len(colors)} colours for {len(points)} points")
  keep = np.isfinite(points).all(1)
  points = points[keep]
  fields = [("x", "<f4"), ("y", "<f4"), ("z", "<f4")]
  if colors is not None:
    colors = colors[keep]
    fields += [("red", "u1"), ("green", "u1"), ("blue", "u1")]
  vertices = np.empty(len(points), dtype=fields)
  for i, axis in enumerate("xyz"):
    vertices[axis] = points[:, i]
  if colors is not None:
    for i, channel in enumerate(("red", "green", "blue")):
      vertices[channel] = colors[:, i]
  header = ["ply", f"format {'binary_little_endian' if binary else 'ascii'} 1.0", f"element vertex {len(points)}"]
  header += [f"property {'float' if kind == '<f4' else 'uchar'} {name}" for name, kind in fields]
  header.append("end_header")
  with open(path, "wb") as f:
    f.write(("\n".join(header) + "\n").encode("ascii"))
    if binary:
      f.write(vertices.tobytes())
    else:
      fmt = ["%.6f"] * 3 + (["%d"] * 3 if colors is not None else [])
      np.savetxt(f, np.stack([vertices[name].astype(np.float64) for name, _ in fields], 1), fmt=fmt)


def read_ply(path) -> tuple[np.ndarray, np.ndarray | None]:
  """Reads what :func:`write_ply` writes -> (points [N, 3] float32, colours [N, 3] uint8 or None)."""
  data = pathlib.Path(path).read_bytes()
  end = data.index(b"end_header\n") + len(b"end_header\n")
  header = data[:end].decode("ascii").splitlines()
  count = int(next(line for line in header if line.startswith("element vertex")).split()[-1])
  names = [line.split()[-1] for line in header if line.startswith("property")]
  fields = [(n, "<f4" if n in "xyz" else "u1") for n in names]
  if "binary_little_endian" in header[1]:
    vertices = np.frombuffer(data[end:], dtype=fields, count=count)
  else:
    table = np.loadtxt(data[end:].decode("ascii").splitlines(), ndmin=2)
    vertices = np.empty(count, dtype=fields)
    for i, (name, _) in enumerate(fields):
      vertices[name] = table[:, i]
  points = np.stack([vertices[a] for a in "xyz"], 1)
  colors = np.stack([vertices[c] for c in ("red", "green", "blue")], 1) if "red" in names else None
  return points, colors


def colorize_depth(depth) -> np.ndarray:
  """depth [H, W(, 1)], NaN where invalid -> BGR uint8 [H, W, 3] (see the module docstring for the mapping)."""
  disp = 1.0 / np.asarray(depth, np.float64).reshape(np.shape(depth)[:2])
  valid = np.isfinite(disp)
  if not valid.any():
    return np.zeros(disp.shape + (3,), np.uint8)
  lo, hi = disp[valid].min(), np.percentile(disp[valid], 95)
  normalised = np.clip((np.where(valid, disp, lo) - lo) / max(hi - lo, 1e-12), 0, 1)
  colour = cv2.applyColorMap(np.round(255 * normalised).astype(np.uint8), COLORMAP)
  colour[~valid] = 0
  return colour


def montage(panels) -> np.ndarray:
  """BGR uint8 panels [H, W, 3] (one size) side by side, scaled down to at most ``MONTAGE_MAX_WIDTH`` wide, with
  an even width and height (video encoders need them)."""
  image = np.concatenate(panels, axis=1)
  height, width = image.shape[:2]
  scale = min(1.0, MONTAGE_MAX_WIDTH / width)
  size = (max(2, int(width * scale) // 2 * 2), max(2, int(height * scale) // 2 * 2))
  return image if size == (width, height) else cv2.resize(image, size, interpolation=cv2.INTER_AREA)


def to_bgr8(image) -> np.ndarray:
  """RGB [H, W, 3] or grey [H, W(, 1)] in [0, 1] -> uint8 BGR / grey for ``cv2.imwrite`` (NaN -> 0)."""
  image = np.asarray(image, np.float32)
  if image.ndim == 3 and image.shape[-1] == 1:
    image = image[..., 0]
  out = np.round(np.clip(np.nan_to_num(image, nan=0.0), 0, 1) * 255).astype(np.uint8)
  return out[..., ::-1] if out.ndim == 3 else out


def _atomic_write_text(path, text: str) -> None:
  """Through a temporary sibling renamed over ``path``, created with the umask's permissions like any output
  (``tempfile.mkstemp`` would leave it readable by its owner only)."""
  path = pathlib.Path(path)
  path.parent.mkdir(parents=True, exist_ok=True)
  tmp = path.parent / f".{path.name}.{os.getpid()}.{secrets.token_hex(4)}"
  with os.fdopen(os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666), "w") as f:
    f.write(text)
  os.replace(tmp, path)


def write_json(path, report: dict) -> None:
  """Writes a report (atomically: a reader never sees half a file)."""
  _atomic_write_text(path, json.dumps(report, indent=2, default=_json_default) + "\n")


def _json_default(value):
  if isinstance(value, np.generic):
    return value.item()
  if isinstance(value, np.ndarray):
    return value.tolist()
  raise TypeError(f"cannot write {type(value).__name__} to JSON")


def write_metrics_csv(path, rows: list[dict], extra_columns=()) -> None:
  """rows of {"row": label, abs_rel ... a3, extra...} -> CSV with the paper's column order after the label."""
  columns = ["row", *METRIC_NAMES, *extra_columns]
  buffer = io.StringIO(newline="")
  writer = csv.DictWriter(buffer, fieldnames=columns, extrasaction="ignore")
  writer.writeheader()
  writer.writerows(rows)
  _atomic_write_text(path, buffer.getvalue())
