"""Validity masks for the losses: the field of view (and, optionally, unsaturated pixels) that a term may read.

A mask is float ``[B, H, W, 1]`` with 1 where a pixel may be read and 0 elsewhere. A loss whose value at a pixel
reads a 3x3 window (SSIM) counts only pixels whose whole window is valid (``inside_windows``); a term at a coarser
scale counts only pixels whose every full-resolution pixel is valid (``shrink``). With an all-ones mask every
function here returns what the unmasked computation would (``masked_mean`` is then ``jnp.mean``).
"""
import jax
import jax.numpy as jnp

from delightmono_jax.ops.checks import check_shape


def masked_mean(x: jax.Array, mask: jax.Array, axis=None, keepdims: bool = False) -> jax.Array:
  """The mean of ``x`` over the elements where ``mask`` (broadcast against ``x``) is 1; 0 where none is.

  Elements outside the mask are never read, not even multiplied by 0 (a NaN there stays out of the result).
  """
  mask = jnp.broadcast_to(mask, x.shape).astype(x.dtype)
  total = jnp.sum(jnp.where(mask > 0, x, 0.0), axis=axis, keepdims=keepdims)
  return total / jnp.maximum(jnp.sum(mask, axis=axis, keepdims=keepdims), 1.0)


def inside_windows(mask: jax.Array) -> jax.Array:
  """1 where the 3x3 window around a pixel lies inside ``mask`` ``[B, H, W, 1]``.

  The image border is padded by reflection, as SSIM pads the images, so an all-ones mask stays all ones.
  """
  check_shape("mask", mask, "[B, H, W, 1]", rank=4, last=1)
  padded = jnp.pad(mask, ((0, 0), (1, 1), (1, 1), (0, 0)), mode="reflect")
  window = (1, 3, 3, 1)
  return jax.lax.reduce_window(padded, jnp.inf, jax.lax.min, window, (1, 1, 1, 1), "VALID")


def shrink(mask: jax.Array, factor: int) -> jax.Array:
  """``[B, H, W, 1] -> [B, H/f, W/f, 1]``: 1 where every pixel of the ``f x f`` block is valid."""
  if factor == 1:
    return mask
  b, h, w, c = mask.shape
  return mask.reshape(b, h // factor, factor, w // factor, factor, c).min(axis=(2, 4))


def unsaturated(images: jax.Array, threshold: float) -> jax.Array:
  """1 where the brightest channel of ``images [..., 3]`` (in [0, 1]) lies below ``threshold`` (a specular
  highlight's pixels reach it): ``[..., 1]``."""
  return (jnp.max(images, axis=-1, keepdims=True) < threshold).astype(images.dtype)


def field_of_view(batch: dict) -> jax.Array:
  """``batch['fov_mask']`` as float ``[B, H, W, 1]``; all ones for a batch without one."""
  if "fov_mask" in batch:
    return batch["fov_mask"].astype(jnp.float32)
  images = batch["images"]
  return jnp.ones(images.shape[:1] + images.shape[2:4] + (1,), jnp.float32)
