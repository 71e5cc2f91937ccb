"""Image conventions shared by the model and the losses: float frames in [0, 1], bilinear resizing."""
import jax
import jax.numpy as jnp


def to_float(images: jax.Array) -> jax.Array:
  """uint8 frames (as shipped to the device) or floats -> float32 in [0, 1]."""
  if images.dtype == jnp.uint8:
    return images.astype(jnp.float32) / 255.0
  return images.astype(jnp.float32)


def resize_bilinear(x: jax.Array, height: int, width: int) -> jax.Array:
  """``[B, h, w, C] -> [B, height, width, C]``, bilinear without antialiasing (torch ``F.interpolate(mode="bilinear",
  align_corners=False)``); ``x`` itself when it has that size already."""
  if x.shape[1:3] == (height, width):
    return x
  return jax.image.resize(x, (x.shape[0], height, width, x.shape[3]), method="linear", antialias=False)
