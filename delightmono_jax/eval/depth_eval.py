"""Depth scores of predicted disparities against ground truth under a :class:`~.protocols.Protocol`.

The protocol decides the valid pixels, the resize, the scale and the clipping; the per-frame metric itself is
:func:`delightmono_jax.ops.metrics.depth_errors`. Results are means over frames with Student-t 95% confidence
intervals (as EndoDAC prints them), the number of frames, the scale ratios, and the frames dropped because no
ground-truth pixel was valid.
"""
import dataclasses
from typing import Optional, Sequence

import cv2
import numpy as np
import scipy.stats

from delightmono_jax.eval.protocols import Protocol
from delightmono_jax.ops.metrics import METRIC_NAMES, depth_errors


@dataclasses.dataclass
class ScaledFrame:
  """One frame after the protocol: ``gt``/``pred`` are the valid pixels (1-D, pred scaled and clipped),
  ``mask`` [Hg, Wg] says where they are, ``ratio`` is the scale applied (after ``scale_factor``)."""
  index: int
  gt: np.ndarray
  pred: np.ndarray
  mask: np.ndarray
  ratio: float


def prediction_at_gt_size(disp, gt_shape, protocol: Protocol) -> np.ndarray:
  """disp [h, w] or [h, w, 1] (scaled disparity, ``ops.metrics.disp_to_depth``) -> depth [Hg, Wg].

  ``cv2.resize`` with its default bilinear interpolation, as AF-SfMLearner (``resize="disparity"``: resize,
  then invert).
  """
  disp = np.asarray(disp, np.float32)
  if disp.ndim == 3 and disp.shape[-1] == 1:
    disp = disp[..., 0]
  if disp.ndim != 2:
    raise ValueError(f"predicted disparity: got shape {disp.shape}, expected [h, w] or [h, w, 1]")
  size = (gt_shape[1], gt_shape[0])
  if protocol.resize == "disparity":
    return 1.0 / cv2.resize(disp, size)
  return cv2.resize(1.0 / disp, size)


def _scale(gt, pred, scaling: str) -> float:
  if scaling == "median":
    return float(np.median(gt) / np.median(pred))
  if scaling == "least_squares":
    return float(np.sum(gt * pred) / np.sum(pred * pred))
  return 1.0


def scale_frames(gt_depths: Sequence[np.ndarray], pred_disps: Sequence[np.ndarray], protocol: Protocol,
                 sequences: Optional[Sequence] = None) -> tuple[list[ScaledFrame], list[int]]:
  """Applies the protocol to every frame.

  Args:
    gt_depths: N arrays [Hg, Wg] (0 or out-of-cap = invalid).
    pred_disps: N arrays [h, w] or [h, w, 1], scaled disparities.
    protocol: the evaluation protocol.
    sequences: N sequence ids, needed for ``scale_scope="sequence"``.
  Returns:
    (frames with at least one valid pixel, indices of the frames dropped for empty ground truth).
  """
  if len(gt_depths) != len(pred_disps):
    raise ValueError(f"{len(gt_depths)} ground-truth depths but {len(pred_disps)} predictions")
  if protocol.scale_scope == "sequence" and (sequences is None or len(sequences) != len(gt_depths)):
    raise ValueError(f"protocol {protocol.name!r} scales per sequence: pass one sequence id per frame "
                     f"(got {None if sequences is None else len(sequences)} for {len(gt_depths)} frames)")
  raw, dropped = [], []
  for i, (gt, disp) in enumerate(zip(gt_depths, pred_disps)):
    gt = np.asarray(gt, np.float64)
    mask = protocol.valid_mask(gt)
    if not mask.any():
      dropped.append(i)
      continue
    pred = prediction_at_gt_size(disp, gt.shape, protocol).astype(np.float64) * protocol.scale_factor
    raw.append((i, gt[mask], pred[mask], mask))
  if protocol.scale_scope == "sequence":
    ratios = {}
    for seq in dict.fromkeys(sequences[i] for i, *_ in raw):
      members = [r for r in raw if sequences[r[0]] == seq]
      ratios[seq] = _scale(np.concatenate([r[1] for r in members]), np.concatenate([r[2] for r in members]),
                           protocol.scaling)
    frame_ratios = [ratios[sequences[i]] for i, *_ in raw]
  else:
    frame_ratios = [_scale(g, p, protocol.scaling) for _, g, p, _ in raw]
  frames = []
  for (i, g, p, mask), ratio in zip(raw, frame_ratios):
    p = p * ratio
    if protocol.clip:
      p = np.clip(p, protocol.min_depth, protocol.max_depth)
    frames.append(ScaledFrame(i, g, p, mask, ratio))
  return frames, dropped


def frame_errors(gt, pred, protocol: Protocol) -> dict:
  """The metrics of already masked and scaled pixels (1-D), through ``ops.metrics.depth_errors``."""
  caps = (protocol.min_depth, protocol.max_depth) if protocol.clip else (0.0, np.inf)
  errors = depth_errors(gt[None, :], pred[None, :], *caps, median_scaling=False)
  return {name: errors[name] for name in METRIC_NAMES}


def t_interval_half_width(values) -> np.ndarray:
  """Half the width of the Student-t 95% interval of the mean over axis 0 (NaN for fewer than 2 values)."""
  values = np.asarray(values, np.float64)
  n = len(values)
  if n < 2:
    return np.full(values.shape[1:], np.nan)
  return scipy.stats.t.ppf(0.975, n - 1) * values.std(0, ddof=1) / np.sqrt(n)


def mean_and_ci(per_frame: Sequence[dict]) -> tuple[dict, dict]:
  """Means over frames and Student-t 95% intervals ``(lo, hi)`` (NaN for fewer than 2 frames)."""
  values = np.array([[f[name] for name in METRIC_NAMES] for f in per_frame], np.float64)
  mean = values.mean(0)
  half = t_interval_half_width(values)
  return ({name: float(m) for name, m in zip(METRIC_NAMES, mean)},
          {name: (float(m - h), float(m + h)) for name, m, h in zip(METRIC_NAMES, mean, half)})


@dataclasses.dataclass
class DepthResult:
  """Mean metrics (paper's column order), their 95% CIs, and what is needed to compare with others."""
  protocol: Protocol
  metrics: dict
  ci95: dict
  num_frames: int
  dropped_frames: list
  ratios: np.ndarray
  per_frame: list

  def ratio_stats(self) -> dict:
    """Mean, std and median of the scale ratios, and AF-SfMLearner's printed std(ratios / median)."""
    if self.protocol.scaling == "none" or not len(self.ratios):
      return {}
    med = float(np.median(self.ratios))
    return {"mean": float(np.mean(self.ratios)), "std": float(np.std(self.ratios)), "median": med,
            "std_over_median": float(np.std(self.ratios / med))}

  def to_dict(self) -> dict:
    return {"protocol": self.protocol.to_dict(), "protocol_description": self.protocol.describe(),
            "metrics": self.metrics, "ci95": {k: list(v) for k, v in self.ci95.items()},
            "num_frames": self.num_frames, "num_dropped_empty_gt": len(self.dropped_frames),
            "dropped_frames": list(self.dropped_frames), "scale_ratios": self.ratio_stats()}

  def table(self) -> str:
    """The protocol, the counts, and a metrics table with CIs."""
    return depth_table(self.to_dict())


def depth_table(depth: dict) -> str:
  """:meth:`DepthResult.to_dict`'s dict -> the protocol, the counts, and a metrics table with CIs."""
  lines = [depth["protocol_description"],
           f"frames: {depth['num_frames']} evaluated, {depth['num_dropped_empty_gt']} dropped (no valid gt pixel)"]
  stats = depth["scale_ratios"]
  if stats:
    lines.append(f"scale ratios: mean {stats['mean']:.4g}, std {stats['std']:.4g}, median {stats['median']:.4g}, "
                 f"std/median {stats['std_over_median']:.4f}")
  lines.append("      " + " | ".join(f"{n:>16}" for n in METRIC_NAMES))
  lines.append("mean  " + " | ".join(f"{depth['metrics'][n]:16.4f}" for n in METRIC_NAMES))
  lines.append("ci95  " + " | ".join(f"[{depth['ci95'][n][0]:6.3f},{depth['ci95'][n][1]:7.3f}]" for n in METRIC_NAMES))
  return "\n".join(lines)


def evaluate_depth(gt_depths, pred_disps, protocol: Protocol, sequences=None) -> DepthResult:
  """Scores N predicted disparities against N ground-truth depths (see :func:`scale_frames`)."""
  frames, dropped = scale_frames(gt_depths, pred_disps, protocol, sequences)
  if not frames:
    raise ValueError(f"no frame has a valid ground-truth pixel under protocol {protocol.name!r} "
                     f"({len(dropped)} frames, caps {protocol.min_depth}..{protocol.max_depth})")
  per_frame = [dict(frame_errors(f.gt, f.pred, protocol), index=f.index, ratio=f.ratio) for f in frames]
  metrics, ci95 = mean_and_ci(per_frame)
  if protocol.scale_scope == "sequence":
    ratios = list({sequences[f.index]: f.ratio for f in frames}.values())  # one per sequence
  else:
    ratios = [f.ratio for f in frames]
  return DepthResult(protocol, metrics, ci95, len(frames), dropped, np.array(ratios, np.float64), per_frame)
