"""Flip test-time augmentation: Monodepth2's post-processing of a disparity and that of the flipped image.

Monodepth2 (``evaluate_depth.py``, ``batch_post_process_disparity``) predicts the disparity ``l`` of an image and
``r`` of its horizontal flip (flipped back), and combines them column by column: with ``x = linspace(0, 1, W)``,
``l_mask = 1 - clip(20 (x - 0.05), 0, 1)`` and ``r_mask`` = ``l_mask`` mirrored,

  out = r_mask * l + l_mask * r + (1 - l_mask - r_mask) * (l + r) / 2,

so the left 5% of the columns come from ``r``, the right 5% from ``l``, the middle is the mean, and linear ramps
over the next 5% join them. The weights sum to 1 per column, so the combination commutes with the affine map from
the sigmoid to the scaled disparity.
"""
import jax
import jax.numpy as jnp

from delightmono_jax.ops.checks import check_shape


def edge_weights(width: int, dtype=jnp.float32) -> jax.Array:
  """Monodepth2's ``l_mask`` over the columns, [W]: 1 up to 5% of the width, 0 from 10%, linear between."""
  x = jnp.linspace(0.0, 1.0, width, dtype=dtype)
  return 1.0 - jnp.clip(20.0 * (x - 0.05), 0.0, 1.0)


def post_process_disparity(disp: jax.Array, flipped_back: jax.Array) -> jax.Array:
  """``[B, H, W, C]`` disparities of the images (``l``) and of their horizontal flips flipped back (``r``) ->
  the combination ``[B, H, W, C]`` (module docstring)."""
  check_shape("disp", disp, "[B, H, W, C]", rank=4)
  if flipped_back.shape != disp.shape:
    raise ValueError(f"flipped_back: got shape {flipped_back.shape}, expected that of disp {disp.shape}")
  l_mask = edge_weights(disp.shape[2], disp.dtype)[:, None]    # [W, 1], broadcast over [B, H, W, C]
  r_mask = l_mask[::-1]
  mean = 0.5 * (disp + flipped_back)
  return r_mask * disp + l_mask * flipped_back + (1.0 - l_mask - r_mask) * mean
