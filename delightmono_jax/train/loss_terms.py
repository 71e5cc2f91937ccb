"""The loss terms of DeLightMono on top of Monodepth2 (docs/losses.md), and their gradient routing.

Each term is a scalar. ``routed=True`` places ``stop_gradient`` at every crossing where a term reads another group's
output without being that group's loss (``R`` in ``L_pe^R``, ``D`` in ``L_rec``), so that one ``jax.grad`` of the
sum gives every parameter group exactly the gradient of its own terms (docs/losses.md, "One train step"):

  depth: L_pe^I + L_pe^R + L_dg + smoothness      pose: L_pe^I + L_pe^R
  reflectance: L_rec                              illumination: L_rec + L_ratio

Stop-gradients that are part of a term's definition are always applied: the degraded image carries no gradient
into ``L`` or ``D``, and the clean disparity is the target of ``L_dg`` (unless ``loss.degradation_form`` is
"two_sided"; with ``loss.degradation_statistics`` "joint", the clean half of the pass it shares with the degraded
frames). The open choices of docs/open_choices.md are ``LossConfig`` fields, today's behaviour the default.

No term reads a pixel outside the field of view (``batch['fov_mask']``, all ones where the data has none): means,
percentiles and depth normalisations run over its pixels (``ops.masks``), a photometric error counts where its SSIM
window and the warped samples lie inside it, and with ``loss.mask_saturated`` the photometric terms also leave out
saturated pixels (specular highlights) of the target and of each source.
"""
import jax
import jax.numpy as jnp
import numpy as np

from delightmono_jax.ops import geometry, illumination, losses, masks, metrics
from delightmono_jax.ops.images import to_float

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


def weight(loss_cfg, name: str, step=None):
  """``loss.w_<name>``; ``L_dg``'s times its warm-up factor at ``step`` (None: after the warm-up), 0 before
  ``loss.degradation_start_step``, then rising linearly to 1 over ``loss.degradation_ramp_steps``."""
  w = getattr(loss_cfg, f"w_{name}")
  if name != "degradation" or step is None:
    return w
  ramp = max(loss_cfg.degradation_ramp_steps, 1)
  return w * jnp.clip((step - loss_cfg.degradation_start_step + 1) / ramp, 0.0, 1.0)


def weighted_sum(terms: dict, loss_cfg, names, step=None) -> jax.Array:
  return sum((weight(loss_cfg, n, step) * terms[n] for n in names if n in terms), jnp.zeros(()))


def _downsample(image, factor):
  """Area (box) downsampling by an integer factor, for the smoothness term's image at each scale."""
  if factor == 1:
    return image
  b, h, w, c = image.shape
  return image.reshape(b, h // factor, factor, w // factor, factor, c).mean(axis=(2, 4))


def _photometric_masks(frames, fov, loss_cfg):
  """The pixels each frame's photometric errors may read, ``[F, B, H, W, 1]``: the field of view, less the
  saturated pixels with ``loss.mask_saturated``."""
  valid = jnp.broadcast_to(fov[None], (frames.shape[1],) + fov.shape)
  if loss_cfg.mask_saturated:
    valid = valid * masks.unsaturated(jnp.moveaxis(frames, 1, 0), loss_cfg.saturation_threshold)
  return valid


def _warp_sources(images, depth, transforms, K, valid):
  """Every source frame of each of ``images`` (``[F-1, B, H, W, C]`` each: the frames, their reflectances) warped
  into the target by one bilinear sampling per source frame, together with its invalid pixels' indicator, which
  samples to exactly 0 where no bilinear weight falls on one. -> (per image, the warped sources ``[F-1]`` of
  ``[B, H, W, C]``; the invalid samples ``[F-1]`` of ``[B, H, W, 1]``)."""
  ends = np.cumsum([image.shape[-1] for image in images]).tolist()
  warped = [geometry.inverse_warp(jnp.concatenate([*(image[i] for image in images), 1.0 - valid[i + 1]], axis=-1),
                                  depth, transforms[i], K)[0] for i in range(images[0].shape[0])]
  per_image = [[w[..., start:end] for w in warped] for start, end in zip([0, *ends], ends)]
  return per_image, [w[..., ends[-1]:] for w in warped]


def _min_reprojection_loss(warped, invalid, sources, target, automask, ssim_weight, rng, valid):
  """Mean over the valid pixels of the per-pixel minimum over warped sources (and, with automask, unwarped ones).

  ``warped``, ``invalid``: from ``_warp_sources``; ``valid [F, B, H, W, 1]``: what the target (0) and each source
  may be read at. A candidate counts where its SSIM window reads valid target pixels and valid warped samples only.
  """
  errors, errors_valid, identity, identity_valid = [], [], [], []
  for i in range(sources.shape[0]):
    errors.append(losses.photometric_error(warped[i], target, ssim_weight))
    # "not outside" rather than "inside": a NaN sample (a broken K or depth) stays valid and shows in the loss
    errors_valid.append(masks.inside_windows(valid[0] * jnp.logical_not(invalid[i] > 0)))
    if automask:
      identity.append(losses.photometric_error(sources[i], target, ssim_weight))
      identity_valid.append(masks.inside_windows(valid[0] * valid[i + 1]))
  error, pixel_valid = losses.masked_min_reprojection(
      jnp.concatenate(errors, axis=-1), jnp.concatenate(errors_valid, axis=-1),
      jnp.concatenate(identity, axis=-1) if automask else None,
      jnp.concatenate(identity_valid, axis=-1) if automask else None, rng)
  return masks.masked_mean(error, pixel_valid)


def reconstruction_term(reflectance, light, disps, batch, cfg, stop) -> jax.Array:
  """``L_rec``: the photometric error of ``R * L * A(D)`` against the un-jittered target, averaged over the depths
  (full resolution, through ``stop``) of the scales of ``loss.reconstruction_scales``."""
  loss_cfg = cfg.loss
  frames = to_float(batch["images"])
  fov = masks.field_of_view(batch)
  target_valid = _photometric_masks(frames, fov, loss_cfg)[0]
  _, height, width, _ = frames[:, 0].shape
  scales = tuple(cfg.model.scales) if loss_cfg.reconstruction_scales == "all" else tuple(cfg.model.scales)[:1]
  normalise = loss_cfg.attenuation_depth == "mean_normalised"
  errors = []
  for s in scales:
    depth = stop(metrics.full_resolution_depth(disps[s], cfg.model.min_depth, cfg.model.max_depth, height, width))
    composed = illumination.ird_compose(reflectance, light, depth, loss_cfg.beta, loss_cfg.attenuation_sign, fov,
                                        normalise)
    errors.append(masks.masked_mean(losses.photometric_error(composed, frames[:, 0], loss_cfg.ssim_weight),
                                    masks.inside_windows(target_valid)))
  return sum(errors) / len(errors)


def compute_terms(outputs: dict, batch: dict, cfg, rng: jax.Array, routed: bool = True) -> dict:
  """Scalar terms of the enabled losses, averaged over the scales where a term has scales.

  ``outputs``: from ``models.delightmono.forward`` with ``Needs.for_training(cfg)``; ``batch['images']`` un-jittered
  frames [B, F, H, W, 3] (uint8 or float), ``batch['fov_mask']`` (optional) the field of view [B, H, W, 1] (1 inside).
  """
  loss_cfg = cfg.loss
  frames = to_float(batch["images"])
  target, sources = frames[:, 0], jnp.moveaxis(frames[:, 1:], 1, 0)
  K, transforms = batch["K"], outputs["T"]
  fov = masks.field_of_view(batch)
  valid = _photometric_masks(frames, fov, loss_cfg)
  stop = jax.lax.stop_gradient if routed else (lambda x: x)
  scales = tuple(cfg.model.scales)
  rngs = jax.random.split(rng, 2 * len(scales))
  terms = {}
  if "reflectance" in outputs and loss_cfg.use_pe_reflectance:
    refl = stop(outputs["reflectance"])
    refl_target, refl_sources = refl[0], refl[1:]
  _, height, width, _ = target.shape
  pe_image, pe_refl, smooth = [], [], []
  for i, s in enumerate(scales):
    disp = outputs["disps"][s]
    depth = metrics.full_resolution_depth(disp, cfg.model.min_depth, cfg.model.max_depth, height, width)
    # (sources, target, the term's values, its noise key) of each photometric term; the frames and their
    # reflectances share each warp's sampling coordinates, so one sampling per source frame serves both
    photometric = []
    if loss_cfg.use_pe_image:
      photometric.append((sources, target, pe_image, rngs[2 * i]))
    if loss_cfg.use_pe_reflectance:
      photometric.append((refl_sources, refl_target, pe_refl, rngs[2 * i + 1]))
    if photometric:
      warped, invalid = _warp_sources([term[0] for term in photometric], depth, transforms, K, valid)
      for (term_sources, term_target, values, key), term_warped in zip(photometric, warped):
        values.append(_min_reprojection_loss(term_warped, invalid, term_sources, term_target, loss_cfg.automask,
                                             loss_cfg.ssim_weight, key, valid))
    if loss_cfg.use_smoothness:
      fov_s = masks.shrink(fov, 2**s)
      normalised = disp / (masks.masked_mean(disp, fov_s, axis=(1, 2, 3), keepdims=True) + 1e-7)
      smooth.append(losses.smoothness_loss(normalised, _downsample(target, 2**s), fov_s) / 2**s)
  for name, values in (("pe_image", pe_image), ("pe_reflectance", pe_refl), ("smoothness", smooth)):
    if values:
      terms[name] = sum(values) / len(values)
  if loss_cfg.use_reconstruction:
    terms["reconstruction"] = reconstruction_term(outputs["reflectance"][0], outputs["light"], outputs["disps"],
                                                  batch, cfg, stop)
  if loss_cfg.use_ratio:
    ratio = dict(hi=loss_cfg.ratio_hi, lo=loss_cfg.ratio_lo, eps=loss_cfg.ratio_eps, mask=fov,
                 grey=loss_cfg.ratio_image)
    terms["ratio"] = jnp.mean(jnp.abs(illumination.percentile_ratio(target, **ratio)
                                      - illumination.percentile_ratio(outputs["light"], **ratio)))
  if loss_cfg.use_degradation:
    clean = jax.lax.stop_gradient if loss_cfg.degradation_form == "one_sided" else (lambda x: x)
    dg_scales = scales if loss_cfg.degradation_scales == "all" else scales[:1]
    target = outputs.get("disps_dg_clean", outputs["disps"])
    terms["degradation"] = sum(
        masks.masked_mean(jnp.abs(clean(target[s]) - outputs["disps_degraded"][s]), masks.shrink(fov, 2**s))
        for s in dg_scales
    ) / len(dg_scales)
  return terms
