"""The loss terms of DeLightMono on top of Monodepth2 (DESIGN.md section 3), and their gradient routing.

Each term is a scalar. ``routed=True`` places ``stop_gradient`` at every crossing where a term reads another group's
output without being that group's loss (``R`` in ``L_pe^R``, ``D`` in ``L_rec``), so that one ``jax.grad`` of the
sum gives every parameter group exactly the gradient of its own terms (DESIGN.md section 4):

  depth: L_pe^I + L_pe^R + L_dg + smoothness      pose: L_pe^I + L_pe^R
  reflectance: L_rec                              illumination: L_rec + L_ratio

Stop-gradients that are part of a term's definition are always applied: the degraded image carries no gradient
into ``L`` or ``D``, and the clean disparity is the target of ``L_dg``.
"""
import jax
import jax.numpy as jnp

from delightmono_jax.ops import geometry, illumination, losses, metrics
from delightmono_jax.train.forward import to_float

GROUP_TERMS = {
    "depth": ("pe_image", "pe_reflectance", "degradation", "smoothness"),
    "pose": ("pe_image", "pe_reflectance"),
    "reflectance": ("reconstruction",),
    "illumination": ("reconstruction", "ratio"),
}
TERMS = ("pe_image", "smoothness", "pe_reflectance", "degradation", "reconstruction", "ratio")


def enabled_terms(loss_cfg) -> tuple[str, ...]:
  return tuple(t for t in TERMS if getattr(loss_cfg, f"use_{t}"))


def idle_groups(loss_cfg) -> tuple[str, ...]:
  """The groups none of whose terms is enabled (the baseline's reflectance and illumination nets)."""
  enabled = set(enabled_terms(loss_cfg))
  return tuple(g for g, names in GROUP_TERMS.items() if not enabled & set(names))


def weighted_sum(terms: dict, loss_cfg, names) -> jax.Array:
  return sum((getattr(loss_cfg, f"w_{n}") * terms[n] for n in names if n in terms), jnp.zeros(()))


def group_losses(terms: dict, loss_cfg) -> dict:
  """Each parameter group's own loss: the weighted sum of its terms (smoothness is weighted per scale)."""
  return {g: weighted_sum(terms, loss_cfg, names) for g, names in GROUP_TERMS.items()}


def _upsample(disp, height, width):
  if disp.shape[1:3] == (height, width):
    return disp
  return jax.image.resize(disp, (disp.shape[0], height, width, 1), method="linear", antialias=False)


def _downsample(image, factor):
  """Area (box) downsampling by an integer factor, for the smoothness term's image at each scale."""
  if factor == 1:
    return image
  b, h, w, c = image.shape
  return image.reshape(b, h // factor, factor, w // factor, factor, c).mean(axis=(2, 4))


def _min_reprojection_loss(sources, target, depth, transforms, K, automask, ssim_weight, rng):
  """Mean over pixels of the per-pixel minimum over warped sources (and, with automask, unwarped ones)."""
  errors = jnp.concatenate(
      [losses.photometric_error(geometry.inverse_warp(sources[i], depth, transforms[i], K)[0], target, ssim_weight)
       for i in range(sources.shape[0])], axis=-1)
  identity = None
  if automask:
    identity = jnp.concatenate([losses.photometric_error(sources[i], target, ssim_weight)
                                for i in range(sources.shape[0])], axis=-1)
  return jnp.mean(losses.min_reprojection(errors, identity, rng))


def compute_terms(outputs: dict, batch: dict, cfg, rng: jax.Array, routed: bool = True,
                  disps_degraded: dict | None = None) -> dict:
  """Scalar terms of the enabled losses, averaged over the scales where a term has scales.

  ``outputs``: from ``forward``; ``batch['images']`` un-jittered frames [B, F, H, W, 3] (uint8 or float);
  ``disps_degraded``: the depth net's output on the degraded target (needed for ``degradation``).
  """
  loss_cfg, model_cfg = cfg.loss, cfg.model
  frames = to_float(batch["images"])
  target, sources = frames[:, 0], jnp.moveaxis(frames[:, 1:], 1, 0)
  _, height, width, _ = target.shape
  K, transforms = batch["K"], outputs["T"]
  stop = jax.lax.stop_gradient if routed else (lambda x: x)
  scales = tuple(model_cfg.scales)
  rngs = jax.random.split(rng, 2 * len(scales))
  terms = {}
  if "reflectance" in outputs and loss_cfg.use_pe_reflectance:
    refl = stop(outputs["reflectance"])
    refl_target, refl_sources = refl[0], refl[1:]
  pe_image, pe_refl, smooth = [], [], []
  for i, s in enumerate(scales):
    disp = outputs["disps"][s]
    _, depth = metrics.disp_to_depth(_upsample(disp, height, width), model_cfg.min_depth, model_cfg.max_depth)
    if i == 0:
      depth0 = depth  # the full-resolution depth of the finest scale: the IRD model's D
    if loss_cfg.use_pe_image:
      pe_image.append(_min_reprojection_loss(sources, target, depth, transforms, K, loss_cfg.automask,
                                             loss_cfg.ssim_weight, rngs[2 * i]))
    if loss_cfg.use_pe_reflectance:
      pe_refl.append(_min_reprojection_loss(refl_sources, refl_target, depth, transforms, K, loss_cfg.automask,
                                            loss_cfg.ssim_weight, rngs[2 * i + 1]))
    if loss_cfg.use_smoothness:
      normalised = disp / (jnp.mean(disp, axis=(1, 2, 3), keepdims=True) + 1e-7)
      smooth.append(losses.smoothness_loss(normalised, _downsample(target, 2**s)) / 2**s)
  for name, values in (("pe_image", pe_image), ("pe_reflectance", pe_refl), ("smoothness", smooth)):
    if values:
      terms[name] = sum(values) / len(values)
  sign, beta = loss_cfg.attenuation_sign, loss_cfg.beta
  if loss_cfg.use_reconstruction:
    recon = illumination.ird_compose(outputs["reflectance"][0], outputs["light"], stop(depth0), beta, sign)
    terms["reconstruction"] = jnp.mean(losses.photometric_error(recon, target, loss_cfg.ssim_weight))
  if loss_cfg.use_ratio:
    terms["ratio"] = jnp.mean(jnp.abs(
        illumination.percentile_ratio(target, loss_cfg.ratio_hi, loss_cfg.ratio_lo, loss_cfg.ratio_eps)
        - illumination.percentile_ratio(outputs["light"], loss_cfg.ratio_hi, loss_cfg.ratio_lo, loss_cfg.ratio_eps)))
  if loss_cfg.use_degradation:
    terms["degradation"] = sum(
        jnp.mean(jnp.abs(jax.lax.stop_gradient(outputs["disps"][s]) - disps_degraded[s])) for s in scales
    ) / len(scales)
  return terms


def degraded_input(outputs: dict, batch: dict, cfg) -> jax.Array:
  """The degraded target ``clip(I_t^aug * L * A(D_t), 0, 1)`` the depth net sees for ``L_dg`` (no gradient)."""
  frames_aug = to_float(batch["images_aug"])
  _, height, width, _ = frames_aug[:, 0].shape
  _, depth0 = metrics.disp_to_depth(_upsample(outputs["disps"][cfg.model.scales[0]], height, width),
                                    cfg.model.min_depth, cfg.model.max_depth)
  degraded = illumination.degrade(frames_aug[:, 0], outputs["light"], depth0, cfg.loss.beta, cfg.loss.attenuation_sign)
  return jax.lax.stop_gradient(degraded)
