"""Monodepth2's photometric terms: SSIM, the photometric error, min-reprojection with automask, smoothness."""
import jax
import jax.numpy as jnp

from delightmono_jax.ops.checks import check_same_hw, check_shape
from delightmono_jax.ops.masks import masked_mean
from delightmono_jax.xla_cpu import box_mean_3x3

SSIM_C1 = 0.01**2
SSIM_C2 = 0.03**2
_EXCLUDED = 1e4  # the error of a candidate that reads an invalid pixel: far above any photometric error (<= 1)


def ssim_loss(x: jax.Array, y: jax.Array) -> jax.Array:
  """``clip((1 - SSIM(x, y)) / 2, 0, 1)`` per pixel and channel, ``[B, H, W, C]`` (Monodepth2's SSIM layer)."""
  check_shape("x", x, "[B, H, W, C]", rank=4)
  if x.shape != y.shape:
    raise ValueError(f"y has shape {tuple(y.shape)}, expected the shape of x {tuple(x.shape)}")
  mu_x, mu_y = box_mean_3x3(x), box_mean_3x3(y)
  sigma_x = box_mean_3x3(x * x) - mu_x**2
  sigma_y = box_mean_3x3(y * y) - mu_y**2
  sigma_xy = box_mean_3x3(x * y) - mu_x * mu_y
  numerator = (2 * mu_x * mu_y + SSIM_C1) * (2 * sigma_xy + SSIM_C2)
  denominator = (mu_x**2 + mu_y**2 + SSIM_C1) * (sigma_x + sigma_y + SSIM_C2)
  return jnp.clip((1 - numerator / denominator) / 2, 0.0, 1.0)


def photometric_error(pred: jax.Array, target: jax.Array, ssim_weight: float = 0.85) -> jax.Array:
  """``w * SSIM_loss + (1 - w) * |pred - target|``, each averaged over channels: ``[B, H, W, 1]``."""
  check_shape("pred", pred, "[B, H, W, C]", rank=4)
  check_same_hw("pred", pred, "target", target)
  l1 = jnp.mean(jnp.abs(pred - target), axis=-1, keepdims=True)
  ssim = jnp.mean(ssim_loss(pred, target), axis=-1, keepdims=True)
  return ssim_weight * ssim + (1.0 - ssim_weight) * l1


def min_reprojection(errors_warped: jax.Array, errors_identity: jax.Array | None, rng: jax.Array | None) -> jax.Array:
  """Per-pixel minimum over sources, with Monodepth2's automask.

  ``errors_warped [B, H, W, S]``: the photometric error of each warped source against the target.
  ``errors_identity [B, H, W, S]`` (or None to disable automasking): the error of each *unwarped* source; a pixel
  where a static source explains the target better than any warp then takes that (gradient-free) value, which
  masks it out. ``1e-5 * N(0, 1)`` noise from ``rng`` breaks ties. Returns ``[B, H, W, 1]``.
  """
  check_shape("errors_warped", errors_warped, "[B, H, W, S]", rank=4)
  candidates = errors_warped
  if errors_identity is not None:
    if errors_identity.shape != errors_warped.shape:
      raise ValueError(f"errors_identity has shape {tuple(errors_identity.shape)}, expected "
                       f"{tuple(errors_warped.shape)} (that of errors_warped)")
    identity = errors_identity
    if rng is not None:
      identity = identity + 1e-5 * jax.random.normal(rng, identity.shape, identity.dtype)
    candidates = jnp.concatenate([identity, errors_warped], axis=-1)
  return jnp.min(candidates, axis=-1, keepdims=True)


def masked_min_reprojection(errors_warped: jax.Array, valid_warped: jax.Array, errors_identity: jax.Array | None,
                            valid_identity: jax.Array | None, rng: jax.Array | None) -> tuple[jax.Array, jax.Array]:
  """:func:`min_reprojection` over the valid candidates only (``valid_* [B, H, W, S]``, 1 where a candidate's error
  reads valid pixels alone). Returns ``(error [B, H, W, 1], valid [B, H, W, 1])``: ``valid`` is 1 where some warped
  candidate is valid (a pixel that no warp explains carries no information, automask or not)."""
  warped = jnp.where(valid_warped > 0, errors_warped, _EXCLUDED)
  identity = None if errors_identity is None else jnp.where(valid_identity > 0, errors_identity, _EXCLUDED)
  return min_reprojection(warped, identity, rng), jnp.max(valid_warped, axis=-1, keepdims=True)


def smoothness_loss(disp: jax.Array, image: jax.Array, mask: jax.Array | None = None) -> jax.Array:
  """Edge-aware smoothness ``mean|dx d| e^{-|dx I|} + mean|dy d| e^{-|dy I|}`` on the disparity given.

  ``disp [B, H, W, 1]`` (callers normalise it by its mean first, as Monodepth2 does), ``image [B, H, W, C]`` at
  the same size; the image gradient is the channel mean of absolute differences. With ``mask [B, H, W, 1]`` a
  difference counts where both of its pixels are valid. Returns a scalar.
  """
  check_shape("disp", disp, "[B, H, W, 1]", rank=4, last=1)
  check_shape("image", image, "[B, H, W, C]", rank=4)
  check_same_hw("disp", disp, "image", image)
  disp_dx = jnp.abs(disp[:, :, :-1] - disp[:, :, 1:])
  disp_dy = jnp.abs(disp[:, :-1] - disp[:, 1:])
  image_dx = jnp.mean(jnp.abs(image[:, :, :-1] - image[:, :, 1:]), axis=-1, keepdims=True)
  image_dy = jnp.mean(jnp.abs(image[:, :-1] - image[:, 1:]), axis=-1, keepdims=True)
  mask = jnp.ones_like(disp) if mask is None else mask
  return (masked_mean(disp_dx * jnp.exp(-image_dx), mask[:, :, :-1] * mask[:, :, 1:])
          + masked_mean(disp_dy * jnp.exp(-image_dy), mask[:, :-1] * mask[:, 1:]))
