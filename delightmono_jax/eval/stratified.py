"""Depth errors by illumination: the paper's claim about dark regions, measured directly.

Pixels are binned by an illumination value: on synthetic data the ground-truth illumination map (the irradiance
factor the albedo is multiplied by), on real data the image brightness (mean of RGB). The bin edges are the
quantiles of that value over the valid pixels of *all* evaluated frames (so the first bin is the darkest quarter
of the test set, not of each frame). Each frame is scaled by the protocol once, over all its valid pixels; the
metrics are then computed per frame over the pixels of each bin and averaged over the frames that have pixels in
that bin.
"""
import cv2
import numpy as np

from delightmono_jax.eval.depth_eval import frame_errors, mean_and_ci, scale_frames
from delightmono_jax.eval.protocols import Protocol


def brightness(image) -> np.ndarray:
  """image [H, W, 3] in [0, 1] -> grey [H, W] (mean of RGB, as the ratio loss)."""
  image = np.asarray(image, np.float32)
  if image.ndim != 3 or image.shape[-1] != 3:
    raise ValueError(f"image: got shape {image.shape}, expected [H, W, 3]")
  return image.mean(-1)


def _at_size(x, shape) -> np.ndarray:
  x = np.asarray(x, np.float32)
  if x.ndim == 3 and x.shape[-1] == 1:
    x = x[..., 0]
  if x.shape != tuple(shape):
    x = cv2.resize(x, (shape[1], shape[0]))
  return x


def stratified_errors(gt_depths, pred_disps, strata, protocol: Protocol, num_bins: int = 4,
                      sequences=None) -> dict:
  """Metrics per illumination bin.

  Args:
    gt_depths: N arrays [Hg, Wg]; pred_disps: N arrays [h, w(, 1)] (scaled disparities).
    strata: N arrays [Hs, Ws(, 1)], the illumination value per pixel (resized bilinearly to the gt size).
    protocol: the evaluation protocol (masks, scaling, clipping).
    num_bins: 4 gives quartiles.
  Returns:
    {"edges": [num_bins + 1], "bins": [{"range": (lo, hi), "metrics", "ci95", "num_frames", "num_pixels"}]}
  """
  if len(strata) != len(gt_depths):
    raise ValueError(f"{len(strata)} illumination maps for {len(gt_depths)} frames")
  frames, _ = scale_frames(gt_depths, pred_disps, protocol, sequences)
  if not frames:
    raise ValueError(f"no frame has a valid ground-truth pixel under protocol {protocol.name!r}")
  values = [_at_size(strata[f.index], f.mask.shape)[f.mask] for f in frames]
  edges = np.quantile(np.concatenate(values), np.linspace(0, 1, num_bins + 1))
  bins = []
  for b in range(num_bins):
    per_frame, pixels = [], 0
    for frame, value in zip(frames, values):
      upper = value <= edges[b + 1] if b == num_bins - 1 else value < edges[b + 1]
      inside = (value >= edges[b]) & upper
      if inside.any():
        per_frame.append(frame_errors(frame.gt[inside], frame.pred[inside], protocol))
        pixels += int(inside.sum())
    entry = {"range": (float(edges[b]), float(edges[b + 1])), "num_frames": len(per_frame), "num_pixels": pixels}
    if per_frame:
      entry["metrics"], entry["ci95"] = mean_and_ci(per_frame)
    bins.append(entry)
  return {"edges": edges.tolist(), "bins": bins, "protocol": protocol.to_dict()}
