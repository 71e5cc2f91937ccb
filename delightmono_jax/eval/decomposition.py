"""Decomposition scores on synthetic data: reflectance against the ground-truth albedo, light field against
the ground-truth illumination map (no real dataset has either).

Both predictions are defined up to a scale (the reflectance net's range and the light field's peak are free), so
the errors are scale invariant: ``si = min_s |s p - g|^2 / |g|^2 = 1 - (p . g)^2 / (|p|^2 |g|^2)`` over the valid
pixels, per channel and averaged over channels (0 = equal up to scale, 1 = orthogonal). The light field is also
scored by the Pearson correlation with the illumination map. Scores are means over frames.
"""
import cv2
import numpy as np


def scale_invariant_error(pred, gt, mask=None) -> float:
  """pred, gt [H, W] or [H, W, C]; mask bool [H, W] -> the channel mean of ``min_s |s p - g|^2 / |g|^2``."""
  pred, gt = _channels(pred), _channels(gt)
  if pred.shape != gt.shape:
    raise ValueError(f"pred {pred.shape} and gt {gt.shape} must have the same shape")
  select = np.ones(pred.shape[:2], bool) if mask is None else np.asarray(mask, bool)
  p, g = pred[select], gt[select]
  errors = 1.0 - np.sum(p * g, 0) ** 2 / np.maximum(np.sum(p * p, 0) * np.sum(g * g, 0), 1e-30)
  return float(np.mean(errors))


def pearson(pred, gt, mask=None) -> float:
  """Correlation of two single-channel maps [H, W(, 1)] over the masked pixels (NaN if either is constant)."""
  p, g = _channels(pred)[..., 0], _channels(gt)[..., 0]
  if mask is not None:
    p, g = p[np.asarray(mask, bool)], g[np.asarray(mask, bool)]
  p, g = p.ravel() - p.mean(), g.ravel() - g.mean()
  denominator = np.sqrt(np.sum(p * p) * np.sum(g * g))
  return float(np.sum(p * g) / denominator) if denominator > 0 else float("nan")


def _channels(x) -> np.ndarray:
  x = np.asarray(x, np.float64)
  return x[..., None] if x.ndim == 2 else x


def _resized(x, shape) -> np.ndarray:
  x = np.asarray(x, np.float32)
  if x.shape[:2] == tuple(shape):
    return x
  return cv2.resize(x, (shape[1], shape[0]))


def decomposition_scores(reflectances, albedos, lights, illuminations, masks=None) -> dict:
  """Per-frame scores averaged over N frames.

  Args:
    reflectances: N predicted R [H, W, 3]; albedos: N ground-truth albedo [Ha, Wa, 3] (linear).
    lights: N predicted light fields L [H, W, 1]; illuminations: N ground-truth illumination maps [Ha, Wa].
    masks: optional N bool [Ha, Wa] (e.g. the renderer's ``valid``); predictions are resized (bilinear) to the
      ground-truth size.
  Returns:
    {"reflectance_si", "light_si", "light_pearson", "num_frames"}; a score NaN in every frame (the correlation
    with a constant map) is NaN.
  """
  n = len(reflectances)
  if not n == len(albedos) == len(lights) == len(illuminations):
    raise ValueError(f"frame counts differ: {n} reflectances, {len(albedos)} albedos, {len(lights)} light fields, "
                     f"{len(illuminations)} illumination maps")
  scores = {"reflectance_si": [], "light_si": [], "light_pearson": []}
  for i in range(n):
    albedo = np.asarray(albedos[i], np.float32)
    mask = None if masks is None else masks[i]
    light = _resized(lights[i], albedo.shape[:2])
    scores["reflectance_si"].append(scale_invariant_error(_resized(reflectances[i], albedo.shape[:2]), albedo, mask))
    scores["light_si"].append(scale_invariant_error(light, illuminations[i], mask))
    scores["light_pearson"].append(pearson(light, illuminations[i], mask))
  result = {name: float(np.nanmean(values)) if not np.all(np.isnan(values)) else float("nan")
            for name, values in scores.items()}
  result["num_frames"] = n
  return result
