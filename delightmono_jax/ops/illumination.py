"""The IRD model: the Lambertian light field, depth attenuation, reconstruction, degradation, percentile ratio.

``I = R * L * exp(-beta * D / mean(D))`` (docs/losses.md; the open choices in docs/open_choices.md). Light-field
coordinates: a pixel (u, v) sits at ``(u, v) / S`` and the centre ``c = (cx, cy)`` is given as fractions of the
frame, at ``(cx (W-1), cy (H-1)) / S``, so ``c = (0, 0)`` is the top-left pixel centre, ``(1, 1)`` the bottom-right
one; ``S`` is the frame's width (default), height or diagonal in pixels, so distances are isotropic and independent
of the resolution.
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


LIGHT_UNITS = ("width", "height", "diagonal")


def light_field(theta: jax.Array, center: jax.Array, height: int, width: int, units: str = "width",
                eps: float = LIGHT_EPS) -> jax.Array:
  """``L(p) = (1 + sqrt(|p - c|^2 + eps))^(-theta)``: ``theta [B]``, ``center [B, 2]`` -> ``[B, H, W, 1]``;
  distances in ``units`` of the frame (module docstring)."""
  check_shape("theta", theta, "[B]", rank=1)
  check_shape("center", center, "[B, 2]", rank=2, last=2)
  if units not in LIGHT_UNITS:
    raise ValueError(f"units {units!r}: expected one of {LIGHT_UNITS}")
  size = {"width": width, "height": height, "diagonal": (width**2 + height**2) ** 0.5}[units]
  u = jnp.arange(width, dtype=theta.dtype) / size
  v = jnp.arange(height, dtype=theta.dtype) / size
  cu = center[:, 0] * (width - 1) / size
  cv = center[:, 1] * (height - 1) / size
  d2 = (u[None, None, :] - cu[:, None, None]) ** 2 + (v[None, :, None] - cv[:, None, None]) ** 2
  dist = jnp.sqrt(d2 + eps)
  return jnp.power(1.0 + dist, -theta[:, None, None])[..., None]


def attenuation(depth: jax.Array, beta, sign: float = -1.0, mask: jax.Array | None = None,
                normalise: bool = True) -> jax.Array:
  """``exp(sign * beta * D / mean(D))`` per image, ``[B, H, W, 1]``; sign -1 (default): farther is darker;
  ``normalise=False``: ``exp(sign * beta * D)``, in the depth's own units.

  ``mask [B, H, W, 1]``: the mean is over its pixels (the field of view) only.
  """
  check_shape("depth", depth, "[B, H, W, 1]", rank=4, last=1)
  if not normalise:
    return jnp.exp(sign * beta * depth)
  mask = jnp.ones_like(depth) if mask is None else mask
  normalised = depth / masked_mean(depth, mask, axis=(1, 2, 3), keepdims=True)
  return jnp.exp(sign * beta * normalised)


def ird_compose(reflectance: jax.Array, light: jax.Array, depth: jax.Array, beta, sign: float = -1.0,
                mask: jax.Array | None = None, normalise: bool = True) -> jax.Array:
  """The IRD reconstruction ``R * L * A`` (``[B, H, W, 3]``; ``mask``, ``normalise``: see :func:`attenuation`)."""
  check_shape("reflectance", reflectance, "[B, H, W, C]", rank=4)
  check_shape("light", light, "[B, H, W, 1]", rank=4, last=1)
  return reflectance * light * attenuation(depth, beta, sign, mask, normalise)


def degrade(image: jax.Array, light: jax.Array, depth: jax.Array, beta, sign: float = -1.0,
            mask: jax.Array | None = None, normalise: bool = True) -> jax.Array:
  """The degraded image ``clip(I * L * A, 0, 1)`` of the degradation-consistency loss."""
  return jnp.clip(ird_compose(image, light, depth, beta, sign, mask, normalise), 0.0, 1.0)


GREY = ("mean", "luma", "max")
_LUMA = (0.299, 0.587, 0.114)   # ITU-R BT.601


def grey_image(x: jax.Array, kind: str = "mean") -> jax.Array:
  """``[B, H, W, C]`` -> ``[B, H, W]``: the channel mean, the BT.601 luma of RGB, or the brightest channel. A
  one-channel image (the light field) is its own grey image for all three."""
  if kind not in GREY:
    raise ValueError(f"grey image {kind!r}: expected one of {GREY}")
  if x.shape[-1] == 1:
    return x[..., 0]
  if kind == "luma":
    check_shape("x", x, "[B, H, W, 3]", rank=4, last=3)
    return x @ jnp.asarray(_LUMA, x.dtype)
  return jnp.max(x, axis=-1) if kind == "max" else jnp.mean(x, axis=-1)


def percentile_ratio(x: jax.Array, hi: float = 95.0, lo: float = 20.0, eps: float = 1e-3,
                     mask: jax.Array | None = None, grey: str = "mean") -> jax.Array:
  """``p_hi(g) / (p_lo(g) + eps)`` of the grey image ``g`` (:func:`grey_image`), per image: ``[B, H, W, C]`` ->
  ``[B]``.

  Percentiles interpolate linearly (``jnp.percentile``'s default), over the pixels of ``mask [B, H, W, 1]`` only
  when one is given (the others become NaN, which ``jnp.nanpercentile`` leaves out).
  """
  check_shape("x", x, "[B, H, W, C]", rank=4)
  g = grey_image(x, grey)
  if mask is not None:
    g = jnp.where(mask[..., 0] > 0, g, jnp.nan)
  p = jnp.nanpercentile(g.reshape(x.shape[0], -1), jnp.array([hi, lo], dtype=x.dtype), axis=1)
  return p[0] / (p[1] + eps)
