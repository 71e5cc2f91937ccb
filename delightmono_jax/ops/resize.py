"""torch's ``F.interpolate`` resizes that the Depth Anything / DINOv2 networks use, as separable matrix products.

The interpolation weights of each axis form a constant ``[n_out, n_in]`` matrix, built with numpy when the function
is traced (shapes are static), so a resize is two small matmuls: exact, differentiable, and fast on every backend.
``jax.image.resize`` does not have these two: its cubic kernel is Keys' a = -0.5 (torch uses -0.75) and it has no
align-corners mode.
"""
import jax
import jax.numpy as jnp
import numpy as np

_CUBIC_A = -0.75   # torch's bicubic kernel (upsample_bicubic2d)


def _cubic(distance: np.ndarray) -> np.ndarray:
  d = np.abs(distance)
  a = _CUBIC_A
  near = ((a + 2) * d - (a + 3)) * d * d + 1
  far = ((a * d - 5 * a) * d + 8 * a) * d - 4 * a
  return np.where(d <= 1, near, np.where(d < 2, far, 0.0))


def bicubic_matrix(n_in: int, n_out: int, scale: float | None = None) -> np.ndarray:
  """``[n_out, n_in]`` weights of torch ``interpolate(mode="bicubic", align_corners=False)`` along one axis.

  ``scale``: the scale factor torch was given (its source coordinate is ``(i + 0.5) / scale - 0.5``, even where
  ``n_out = floor(n_in * scale)`` makes ``n_out / n_in`` differ from it); None: the size was given, scale
  ``n_out / n_in``. Taps beyond the border repeat the edge sample, as torch's do."""
  scale = n_out / n_in if scale is None else scale
  source = (np.arange(n_out) + 0.5) / scale - 0.5
  left = np.floor(source)
  weights = np.zeros((n_out, n_in))
  rows = np.arange(n_out)
  for tap in range(-1, 3):
    index = left + tap
    np.add.at(weights, (rows, np.clip(index, 0, n_in - 1).astype(int)), _cubic(source - index))
  return weights.astype(np.float32)


def bilinear_align_corners_matrix(n_in: int, n_out: int) -> np.ndarray:
  """``[n_out, n_in]`` weights of torch ``interpolate(mode="bilinear", align_corners=True)`` along one axis: the
  corner samples of input and output coincide."""
  source = np.arange(n_out) * ((n_in - 1) / (n_out - 1) if n_out > 1 else 0.0)
  left = np.minimum(np.floor(source).astype(int), n_in - 1)
  right = np.minimum(left + 1, n_in - 1)
  t = source - left
  weights = np.zeros((n_out, n_in))
  rows = np.arange(n_out)
  np.add.at(weights, (rows, left), 1 - t)
  np.add.at(weights, (rows, right), t)
  return weights.astype(np.float32)


def resize_separable(x: jax.Array, rows: np.ndarray, columns: np.ndarray) -> jax.Array:
  """``[B, h, w, C]`` -> ``[B, H, W, C]`` with ``rows`` ``[H, h]`` and ``columns`` ``[W, w]`` interpolation
  matrices, in ``x``'s dtype (float32 accumulation)."""
  rows, columns = jnp.asarray(rows, x.dtype), jnp.asarray(columns, x.dtype)
  y = jnp.einsum("Hh,bhwc->bHwc", rows, x, preferred_element_type=jnp.float32).astype(x.dtype)
  return jnp.einsum("Ww,bhwc->bhWc", columns, y, preferred_element_type=jnp.float32).astype(x.dtype)


def resize_bilinear_align_corners(x: jax.Array, height: int, width: int) -> jax.Array:
  """``[B, h, w, C] -> [B, height, width, C]``, torch ``interpolate(mode="bilinear", align_corners=True)``."""
  h, w = x.shape[1:3]
  return resize_separable(x, bilinear_align_corners_matrix(h, height), bilinear_align_corners_matrix(w, width))


def resize_bicubic(x: jax.Array, height: int, width: int, scale: tuple[float, float] | None = None) -> jax.Array:
  """``[B, h, w, C] -> [B, height, width, C]``, torch ``interpolate(mode="bicubic", align_corners=False)``, by size
  or (``scale``: per axis, with ``height, width`` = torch's floor of ``h, w`` times it) by scale factor."""
  h, w = x.shape[1:3]
  sy, sx = scale if scale is not None else (None, None)
  return resize_separable(x, bicubic_matrix(h, height, sy), bicubic_matrix(w, width, sx))
