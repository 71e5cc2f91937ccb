"""The IRD model: the Lambertian light field, depth attenuation, reconstruction, degradation, percentile ratio.

``I = R * L * exp(-beta * D / mean(D))`` (docs/losses.md; the open choices in docs/open_choices.md). Light-field coordinates: a pixel (u, v) sits at
``(u, v) / W`` and the centre ``c = (cx, cy)`` is given as fractions of the frame, ``(cx (W-1), cy (H-1)) / W``, so
``c = (0, 0)`` is the top-left pixel centre, ``(1, 1)`` the bottom-right one, and distances are isotropic and
independent of the resolution.
"""
import jax
import jax.numpy as jnp

from delightmono_jax.ops.checks import check_shape
from delightmono_jax.ops.masks import masked_mean

LIGHT_EPS = 1e-8  # inside the square root: a finite gradient exactly at the centre


def light_params(raw: jax.Array, center_range: float = 1.0) -> tuple[jax.Array, jax.Array]:
  """Maps the illumination net's raw ``(a, bx, by) [B, 3]`` to ``theta = softplus(a) [B]`` and the centre
  ``sigmoid(b) * r - (r - 1) / 2 [B, 2]`` (``r > 1`` lets the centre leave the frame)."""
  check_shape("raw", raw, "[B, 3]", rank=2, last=3)
  theta = jax.nn.softplus(raw[:, 0])
  center = jax.nn.sigmoid(raw[:, 1:]) * center_range - (center_range - 1.0) / 2.0
  return theta, center


def light_field(theta: jax.Array, center: jax.Array, height: int, width: int, eps: float = LIGHT_EPS) -> jax.Array:
  """``L(p) = (1 + sqrt(|p - c|^2 + eps))^(-theta)``: ``theta [B]``, ``center [B, 2]`` -> ``[B, H, W, 1]``."""
  check_shape("theta", theta, "[B]", rank=1)
  check_shape("center", center, "[B, 2]", rank=2, last=2)
  u = jnp.arange(width, dtype=theta.dtype) / width
  v = jnp.arange(height, dtype=theta.dtype) / width
  cu = center[:, 0] * (width - 1) / width
  cv = center[:, 1] * (height - 1) / width
  d2 = (u[None, None, :] - cu[:, None, None]) ** 2 + (v[None, :, None] - cv[:, None, None]) ** 2
  dist = jnp.sqrt(d2 + eps)
  return jnp.power(1.0 + dist, -theta[:, None, None])[..., None]


def attenuation(depth: jax.Array, beta, sign: float = -1.0, mask: jax.Array | None = None) -> jax.Array:
  """``exp(sign * beta * D / mean(D))`` per image, ``[B, H, W, 1]``; sign -1 (default): farther is darker.

  ``mask [B, H, W, 1]``: the mean is over its pixels (the field of view) only.
  """
  check_shape("depth", depth, "[B, H, W, 1]", rank=4, last=1)
  mask = jnp.ones_like(depth) if mask is None else mask
  normalised = depth / masked_mean(depth, mask, axis=(1, 2, 3), keepdims=True)
  return jnp.exp(sign * beta * normalised)


def ird_compose(reflectance: jax.Array, light: jax.Array, depth: jax.Array, beta, sign: float = -1.0,
                mask: jax.Array | None = None) -> jax.Array:
  """The IRD reconstruction ``R * L * A`` (``[B, H, W, 3]``; ``mask``: see :func:`attenuation`)."""
  check_shape("reflectance", reflectance, "[B, H, W, C]", rank=4)
  check_shape("light", light, "[B, H, W, 1]", rank=4, last=1)
  return reflectance * light * attenuation(depth, beta, sign, mask)


def degrade(image: jax.Array, light: jax.Array, depth: jax.Array, beta, sign: float = -1.0,
            mask: jax.Array | None = None) -> jax.Array:
  """The degraded image ``clip(I * L * A, 0, 1)`` of the degradation-consistency loss."""
  return jnp.clip(ird_compose(image, light, depth, beta, sign, mask), 0.0, 1.0)


def percentile_ratio(x: jax.Array, hi: float = 95.0, lo: float = 20.0, eps: float = 1e-3,
                     mask: jax.Array | None = None) -> jax.Array:
  """``p_hi(g) / (p_lo(g) + eps)`` of the grey image ``g = mean_c(x)``, per image: ``[B, H, W, C]`` -> ``[B]``.

  Percentiles interpolate linearly (``jnp.percentile``'s default), over the pixels of ``mask [B, H, W, 1]`` only
  when one is given (the others become NaN, which ``jnp.nanpercentile`` leaves out).
  """
  check_shape("x", x, "[B, H, W, C]", rank=4)
  grey = jnp.mean(x, axis=-1)
  if mask is not None:
    grey = jnp.where(mask[..., 0] > 0, grey, jnp.nan)
  p = jnp.nanpercentile(grey.reshape(x.shape[0], -1), jnp.array([hi, lo], dtype=x.dtype), axis=1)
  return p[0] / (p[1] + eps)
