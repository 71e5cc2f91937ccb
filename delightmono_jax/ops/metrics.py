"""Depth from the sigmoid disparity, and the standard depth metrics (numpy, one frame at a time)."""
import numpy as np

from delightmono_jax.ops.images import resize_bilinear

METRIC_NAMES = ("abs_rel", "sq_rel", "rmse", "rmse_log", "a1", "a2", "a3")


def disp_to_depth(sigmoid_disp, min_depth: float, max_depth: float):
  """``disp = 1/max + (1/min - 1/max) * s``, ``depth = 1/disp`` (works on jax and numpy arrays)."""
  if not 0 < min_depth < max_depth:
    raise ValueError(f"depth range ({min_depth}, {max_depth}): expected 0 < min_depth < max_depth (a config's "
                     "model.max_depth=0 means the protocol's: pass the config through config.resolve first)")
  min_disp = 1.0 / max_depth
  max_disp = 1.0 / min_depth
  disp = min_disp + (max_disp - min_disp) * sigmoid_disp
  return disp, 1.0 / disp


def full_resolution_depth(sigmoid_disp, min_depth: float, max_depth: float, height: int, width: int):
  """The depth ``[B, height, width, 1]`` of one scale's sigmoid disparity ``[B, h, w, 1]``: upsampled bilinearly to
  full resolution first, as Monodepth2 does for its losses (jax arrays)."""
  return disp_to_depth(resize_bilinear(sigmoid_disp, height, width), min_depth, max_depth)[1]


def depth_errors(gt, pred, min_depth: float = 1e-3, max_depth: float = 150.0, median_scaling: bool = True) -> dict:
  """abs_rel, sq_rel, rmse, rmse_log, a1, a2, a3 of one frame (SCARED/AF-SfMLearner protocol).

  ``gt`` and ``pred`` ``[H, W]`` at the same size. Pixels with ``min_depth < gt < max_depth`` count; the prediction
  is multiplied by ``median(gt) / median(pred)`` over them (if ``median_scaling``) and *then* clipped to
  ``[min_depth, max_depth]``. The returned dict also holds ``ratio`` (1.0 without scaling). Raises ValueError when no
  ground-truth pixel is valid.
  """
  gt = np.asarray(gt, np.float64)
  pred = np.asarray(pred, np.float64)
  if gt.ndim != 2 or gt.shape != pred.shape:
    raise ValueError(f"gt {gt.shape} and pred {pred.shape} must be [H, W] of the same size")
  mask = (gt > min_depth) & (gt < max_depth)
  if not mask.any():
    raise ValueError(f"no valid ground-truth pixel in ({min_depth}, {max_depth})")
  gt, pred = gt[mask], pred[mask]
  ratio = float(np.median(gt) / np.median(pred)) if median_scaling else 1.0
  pred = np.clip(pred * ratio, min_depth, max_depth)
  thresh = np.maximum(gt / pred, pred / gt)
  return {
      "abs_rel": float(np.mean(np.abs(gt - pred) / gt)),
      "sq_rel": float(np.mean((gt - pred) ** 2 / gt)),
      "rmse": float(np.sqrt(np.mean((gt - pred) ** 2))),
      "rmse_log": float(np.sqrt(np.mean((np.log(gt) - np.log(pred)) ** 2))),
      "a1": float(np.mean(thresh < 1.25)),
      "a2": float(np.mean(thresh < 1.25**2)),
      "a3": float(np.mean(thresh < 1.25**3)),
      "ratio": ratio,
  }
