"""Bilinear sampling in pixel coordinates.

Equivalent to torch's ``grid_sample(mode="bilinear", padding_mode="border", align_corners=True)`` but without the
[-1, 1] normalisation: ``uv[..., 0]`` is the column ``u`` and ``uv[..., 1]`` the row ``v``, pixel centres at integers.
Coordinates are clamped to ``[0, W-1] x [0, H-1]`` (border padding), so their gradient is zero outside the image.
"""
import jax
import jax.numpy as jnp

from delightmono_jax.ops.checks import check_float, check_shape


def bilinear_sample(image: jax.Array, uv: jax.Array) -> jax.Array:
  """Samples ``image[B, H, W, C]`` at ``uv[B, h, w, 2]`` (pixels); returns ``[B, h, w, C]``."""
  check_shape("image", image, "[B, H, W, C]", rank=4)
  check_shape("uv", uv, "[B, h, w, 2]", rank=4, last=2)
  check_float("image", image)
  if uv.shape[0] != image.shape[0]:
    raise ValueError(f"uv has batch {uv.shape[0]} but image has batch {image.shape[0]}")
  b, height, width, channels = image.shape
  u = jnp.clip(uv[..., 0], 0.0, width - 1.0)
  v = jnp.clip(uv[..., 1], 0.0, height - 1.0)
  u0 = jnp.floor(u)
  v0 = jnp.floor(v)
  wu = (u - u0)[..., None]
  wv = (v - v0)[..., None]
  x0 = u0.astype(jnp.int32)
  y0 = v0.astype(jnp.int32)
  x1 = jnp.minimum(x0 + 1, width - 1)
  y1 = jnp.minimum(y0 + 1, height - 1)
  flat = image.reshape(b, height * width, channels)

  def gather(y, x):
    index = (y * width + x).reshape(b, -1, 1)
    return jnp.take_along_axis(flat, index, axis=1).reshape(*uv.shape[:3], channels)

  top = gather(y0, x0) * (1.0 - wu) + gather(y0, x1) * wu
  bottom = gather(y1, x0) * (1.0 - wu) + gather(y1, x1) * wu
  return top * (1.0 - wv) + bottom * wv
