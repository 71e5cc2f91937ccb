"""No loss term reads a pixel outside the field of view, and a frame with a black border scores as its crop.

The terms are computed by ``loss_terms.compute_terms`` from hand-made network outputs, so that the same content
can be given with and without a border. Pixels whose loss reads a border pixel cannot score as in the cropped
frame (the cropped frame's SSIM pads by reflection where the bordered one would read the border), so "equal"
means: over the same pixels, the pixels whose 3x3 window lies inside the content.
"""
import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from delightmono_jax import config as config_lib
from delightmono_jax.ops import geometry, illumination, losses, masks, metrics
from delightmono_jax.train import loss_terms

B, F, H, W = 2, 3, 24, 32      # the content (the cropped frame)
BORDER = 8                     # a multiple of 2**3: every scale's pixels align with the content
SCALES = (0, 1, 2, 3)


def _cfg(**loss):
  cfg = config_lib.Config()
  return config_lib.resolve(dataclasses.replace(cfg, loss=dataclasses.replace(cfg.loss, **loss)))


def _smooth_noise(rng, shape):
  """Random images with structure at a few pixels (SSIM needs some), in [0.05, 0.95]."""
  x = rng.uniform(size=shape)
  x = (x + np.roll(x, 1, -2) + np.roll(x, 1, -3)) / 3
  return (0.05 + 0.9 * x).astype(np.float32)


def _content(seed=0, contraction=True):
  """Cropped frames, K, and outputs; with ``contraction`` both sources sit behind the target, so every warp of a
  content pixel lands inside the content."""
  rng = np.random.default_rng(seed)
  fx = 30.0
  K = np.tile(np.array([[fx, 0, (W - 1) / 2], [0, fx, (H - 1) / 2], [0, 0, 1]], np.float32), (B, 1, 1))
  axisangle = rng.normal(scale=0.002 if contraction else 0.02, size=(F - 1, B, 3))
  translation = (np.array([0.0, 0.0, 0.4]) + rng.normal(scale=0.02, size=(F - 1, B, 3)) if contraction
                 else rng.normal(scale=0.1, size=(F - 1, B, 3)))
  T = geometry.transformation_from_parameters(jnp.asarray(axisangle, jnp.float32),
                                              jnp.asarray(translation, jnp.float32))
  outputs = {"disps": {s: rng.uniform(0.04, 0.08, (B, H >> s, W >> s, 1)).astype(np.float32) for s in SCALES},
             "T": np.asarray(T), "reflectance": _smooth_noise(rng, (F, B, H, W, 3)),
             "light": rng.uniform(0.2, 1.0, (B, H, W, 1)).astype(np.float32)}
  degraded = {s: rng.uniform(0.04, 0.08, (B, H >> s, W >> s, 1)).astype(np.float32) for s in SCALES}
  return {"images": _smooth_noise(rng, (B, F, H, W, 3)), "K": K}, outputs, degraded


def _pad(x, axes, fill=0.0, mode="constant"):
  """Pads the (row, column) axes ``axes`` by the border of their scale (``BORDER / (W / width)``)."""
  width = [(0, 0)] * x.ndim
  for axis in axes:
    b = BORDER * x.shape[axis] // (H if axis == axes[0] else W)
    width[axis] = (b, b)
  return np.pad(x, width, mode="edge") if mode == "edge" else np.pad(x, width, constant_values=fill)


def _bordered(batch, outputs, degraded, fov_content):
  """The same content with a black border: images and maps padded, K shifted, disparities padded by their edge
  (what the network's upsampling then reads at the content's edge is what the cropped frame's clamping reads)."""
  k = batch["K"].copy()
  k[:, :2, 2] += BORDER
  bordered = {"images": _pad(batch["images"], (2, 3)), "K": k,
              "fov_mask": _pad(fov_content, (1, 2)).astype(np.uint8)}
  out = {"disps": {s: _pad(d, (1, 2), mode="edge") for s, d in outputs["disps"].items()}, "T": outputs["T"],
         "reflectance": _pad(outputs["reflectance"], (2, 3)), "light": _pad(outputs["light"], (1, 2))}
  return bordered, out, {s: _pad(d, (1, 2), mode="edge") for s, d in degraded.items()}


def _terms(outputs, batch, cfg, degraded, rng=jax.random.PRNGKey(0)):
  as_jax = jax.tree.map(jnp.asarray, (outputs, batch, degraded))
  terms = loss_terms.compute_terms({**as_jax[0], "disps_degraded": as_jax[2]}, as_jax[1], cfg, rng)
  return {k: float(v) for k, v in terms.items()}


def _interior_mean(x):
  """The mean over the pixels whose 3x3 window lies inside the frame."""
  return float(jnp.mean(x[:, 1:-1, 1:-1]))


def _reference_pe(sources, target, disps, T, K, cfg):
  """Min reprojection of the cropped frames with the plain ops (no mask), averaged over the interior pixels."""
  values = []
  for s in SCALES:
    up = jax.image.resize(jnp.asarray(disps[s]), (B, H, W, 1), "linear", antialias=False)
    _, depth = metrics.disp_to_depth(up, cfg.model.min_depth, cfg.model.max_depth)
    errors = jnp.concatenate([losses.photometric_error(geometry.inverse_warp(
        jnp.asarray(sources[i]), depth, jnp.asarray(T[i]), jnp.asarray(K))[0], jnp.asarray(target))
        for i in range(F - 1)], axis=-1)
    values.append(_interior_mean(losses.min_reprojection(errors, None, None)))
  return np.mean(values)


def test_a_bordered_frame_scores_as_its_crop_over_the_same_pixels():
  cfg = _cfg(automask=False)   # automask's tie-breaking noise is drawn per pixel, so it differs between the sizes
  batch, outputs, degraded = _content()
  bordered = _bordered(batch, outputs, degraded, np.ones((B, H, W, 1)))
  masked = _terms(bordered[1], bordered[0], cfg, bordered[2])
  cropped = _terms(outputs, batch, cfg, degraded)
  # Terms that read single pixels (or pairs, at every scale) score the content exactly as the crop does.
  for name in ("smoothness", "ratio", "degradation"):
    assert masked[name] == pytest.approx(cropped[name], rel=1e-5), name
  # Terms with an SSIM window: the crop's own loss, over its interior pixels (no warp leaves the content here).
  frames = batch["images"]
  target, sources = frames[:, 0], np.moveaxis(frames[:, 1:], 1, 0)
  assert masked["pe_image"] == pytest.approx(_reference_pe(sources, target, outputs["disps"], outputs["T"],
                                                           batch["K"], cfg), rel=1e-5)
  refl = outputs["reflectance"]
  assert masked["pe_reflectance"] == pytest.approx(_reference_pe(refl[1:], refl[0], outputs["disps"], outputs["T"],
                                                                 batch["K"], cfg), rel=1e-5)
  _, depth0 = metrics.disp_to_depth(jnp.asarray(outputs["disps"][0]), cfg.model.min_depth, cfg.model.max_depth)
  recon = illumination.ird_compose(jnp.asarray(refl[0]), jnp.asarray(outputs["light"]), depth0, cfg.loss.beta)
  assert masked["reconstruction"] == pytest.approx(
      _interior_mean(losses.photometric_error(recon, jnp.asarray(target))), rel=1e-5)
  # and the border would have counted: without the mask every term changes
  unmasked = _terms(bordered[1], {k: v for k, v in bordered[0].items() if k != "fov_mask"}, cfg, bordered[2])
  for name, value in masked.items():
    assert abs(unmasked[name] - value) > 1e-3 * abs(value), name


def _disc(radius):
  v, u = np.mgrid[:H, :W]
  inside = (u - (W - 1) / 2) ** 2 + (v - (H - 1) / 2) ** 2 <= radius ** 2
  return np.broadcast_to(inside[None, ..., None], (B, H, W, 1)).astype(np.float32)


def test_no_term_reads_or_moves_a_pixel_outside_the_field_of_view():
  """A circular field of view, any motion, automask on: garbage outside changes no term, and no gradient reaches
  the full-resolution maps there."""
  cfg = _cfg()
  batch, outputs, degraded = _content(seed=1, contraction=False)
  batch, outputs, degraded = _bordered(batch, outputs, degraded, _disc(11.0))
  outside = batch["fov_mask"] == 0
  rng = np.random.default_rng(5)

  def scramble(x, scale=1.0):
    return np.where(np.broadcast_to(outside, x.shape), rng.uniform(0, scale, x.shape), x).astype(x.dtype)

  garbage_batch = {**batch, "images": scramble(batch["images"].transpose(1, 0, 2, 3, 4)).transpose(1, 0, 2, 3, 4)}
  garbage = {**outputs, "reflectance": scramble(outputs["reflectance"]), "light": scramble(outputs["light"]),
             "disps": {**outputs["disps"], 0: scramble(outputs["disps"][0], 0.5)}}
  garbage_degraded = {**degraded, 0: scramble(degraded[0])}
  clean, dirty = _terms(outputs, batch, cfg, degraded), _terms(garbage, garbage_batch, cfg, garbage_degraded)
  assert set(clean) == set(loss_terms.TERMS)
  for name in clean:
    assert dirty[name] == pytest.approx(clean[name], rel=1e-6), name

  def total(maps):
    out = {**outputs, "reflectance": maps["reflectance"], "light": maps["light"],
           "disps": {**outputs["disps"], 0: maps["disp0"]}, "disps_degraded": jax.tree.map(jnp.asarray, degraded)}
    terms = loss_terms.compute_terms(out, jax.tree.map(jnp.asarray, batch), cfg, jax.random.PRNGKey(0), False)
    return sum(terms.values())

  maps = {"reflectance": jnp.asarray(outputs["reflectance"]), "light": jnp.asarray(outputs["light"]),
          "disp0": jnp.asarray(outputs["disps"][0])}
  grads = jax.grad(total)(maps)
  for name, grad in grads.items():
    grad = np.asarray(grad)
    assert np.abs(grad[np.broadcast_to(outside, grad.shape)]).max() == 0.0, name
    assert np.abs(grad[~np.broadcast_to(outside, grad.shape)]).max() > 0.0, name


def test_saturated_pixels_leave_the_photometric_terms_only_when_asked():
  batch, outputs, degraded = _content(seed=2)
  batch["fov_mask"] = np.ones((B, H, W, 1), np.uint8)
  brighter = {**batch, "images": batch["images"].copy()}
  batch["images"][:, 0, 8:14, 10:18] = 0.99          # a specular highlight in the target ...
  brighter["images"][:, 0, 8:14, 10:18] = 1.0         # ... of another (saturated) brightness
  for switch, changes in ((True, False), (False, True)):
    cfg = _cfg(mask_saturated=switch, saturation_threshold=0.98)
    a, b = _terms(outputs, batch, cfg, degraded), _terms(outputs, brighter, cfg, degraded)
    for name in ("pe_image", "reconstruction"):
      assert (abs(a[name] - b[name]) > 1e-7) == changes, (name, switch)
  # in each source frame too: its highlight, warped into the target, leaves the photometric term
  for source in range(1, batch["images"].shape[1]):
    dim, bright = ({**batch, "images": batch["images"].copy()} for _ in range(2))
    dim["images"][:, source, 8:14, 10:18] = 0.99
    bright["images"][:, source, 8:14, 10:18] = 1.0
    for switch, changes in ((True, False), (False, True)):
      cfg = _cfg(mask_saturated=switch, saturation_threshold=0.98)
      a, b = _terms(outputs, dim, cfg, degraded), _terms(outputs, bright, cfg, degraded)
      assert (abs(a["pe_image"] - b["pe_image"]) > 1e-7) == changes, (source, switch)


def test_masked_percentile_ratio_and_shrinking():
  rng = np.random.default_rng(3)
  x = rng.uniform(size=(2, 6, 8, 3)).astype(np.float32)
  mask = (rng.uniform(size=(2, 6, 8, 1)) > 0.4).astype(np.float32)
  got = np.asarray(illumination.percentile_ratio(jnp.asarray(x), 90.0, 25.0, 1e-3, jnp.asarray(mask)))
  grey = x.mean(-1)
  for i in range(2):
    valid = grey[i][mask[i, ..., 0] > 0]
    hi, lo = np.percentile(valid, [90, 25])
    assert got[i] == pytest.approx(hi / (lo + 1e-3), rel=1e-5)
  np.testing.assert_allclose(illumination.percentile_ratio(jnp.asarray(x)),
                             illumination.percentile_ratio(jnp.asarray(x), mask=jnp.ones((2, 6, 8, 1))))
  small = np.asarray(masks.shrink(jnp.asarray(mask), 2))
  np.testing.assert_array_equal(small, mask.reshape(2, 3, 2, 4, 2, 1).min(axis=(2, 4)))
  window = np.asarray(masks.inside_windows(jnp.asarray(mask)))
  padded = np.pad(mask, ((0, 0), (1, 1), (1, 1), (0, 0)), mode="reflect")
  expected = np.min([padded[:, i:i + 6, j:j + 8] for i in range(3) for j in range(3)], axis=0)
  np.testing.assert_array_equal(window, expected)
  assert float(masks.masked_mean(jnp.array([1.0, np.nan, 3.0]), jnp.array([1.0, 0.0, 1.0]))) == 2.0
