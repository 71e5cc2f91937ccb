"""Depth evaluation protocols: which pixels count, how the scale is fixed, how the prediction is clipped.

Published endoscopic depth numbers differ mostly through these choices, so a protocol is data, has a name, and
every result carries it. Presets:

- ``scared_af``: AF-SfMLearner's ``evaluate_depth.py`` on SCARED. The predicted (scaled) disparity is resized to
  the ground-truth size with ``cv2.resize`` (bilinear) and inverted; pixels with 1e-3 < gt < 150 mm count; per
  frame the prediction is multiplied by median(gt) / median(pred) over those pixels, then clipped to
  [1e-3, 150]; metrics are averaged over frames.
- ``hamlyn_endodac``: EndoDAC's ``evaluate_depth.py`` on Hamlyn: the same caps (1e-3, 150 mm), per-frame median
  scaling and clipping. EndoDAC crops the frames of rectified sequences > 13 to columns 180:590 in its data loader
  (image and ground truth alike, before resizing), so that crop belongs to the Hamlyn dataset reader, not to the
  evaluation mask; this preset records it in ``notes``.
- ``synthetic``: the built-in renderer (depth in mm, scenes of about 30-150 mm, 0 = invalid). Valid
  1 < gt < 300 mm: the lower cap only drops invalid pixels, the upper one sits above every rendered depth, so no
  ground-truth pixel of the scene is dropped and it clips only runaway predictions. Per-frame median scaling as
  in ``scared_af`` so the numbers read the same way.

Which protocol a result uses when none is named depends on the dataset alone (``protocol_for``), whether training,
its validation, its end-of-training test evaluation or ``delightmono evaluate`` computed it.
"""
import dataclasses
from typing import Optional

import numpy as np

SCALINGS = ("none", "median", "least_squares")
SCALE_SCOPES = ("frame", "sequence")


@dataclasses.dataclass(frozen=True)
class Protocol:
  """How predictions are compared with ground-truth depth.

  Attributes:
    name: preset name (or a user's label).
    min_depth, max_depth: a gt pixel counts where min_depth < gt < max_depth; after scaling the prediction is
      clipped to [min_depth, max_depth] when ``clip`` is set.
    scaling: "none", "median" (median(gt) / median(pred) over valid pixels) or "least_squares"
      (argmin_s sum (s * pred - gt)^2 = sum(gt * pred) / sum(pred^2)).
    scale_scope: "frame" (one factor per frame) or "sequence" (one factor from the pooled valid pixels of every
      frame of a sequence).
    scale_factor: a fixed factor applied to the prediction before ``scaling`` (AF-SfMLearner's
      ``pred_depth_scale_factor``).
    clip: clip the scaled prediction to [min_depth, max_depth].
    crop: optional evaluation crop (top, bottom, left, right) as fractions of the gt height/width; pixels outside
      do not count (the KITTI Eigen crop is (0.40810811, 0.99189189, 0.03594771, 0.96405229)).
    resize: "disparity" (resize the disparity to the gt size, then invert; AF-SfMLearner) or "depth" (invert,
      then resize).
    notes: what the protocol leaves to the data loader (crops applied to the images, units, sources).
    model_max_depth: the depth head's range (``model.max_depth``) of a model trained on this protocol's data when
      the config leaves it at 0 (AF-SfMLearner trains with 150 on SCARED; the synthetic scenes lie below 100).
  """
  name: str
  min_depth: float = 1e-3
  max_depth: float = 150.0
  scaling: str = "median"
  scale_scope: str = "frame"
  scale_factor: float = 1.0
  clip: bool = True
  crop: Optional[tuple[float, float, float, float]] = None
  resize: str = "disparity"
  notes: str = ""
  model_max_depth: float = 150.0

  def __post_init__(self):
    if self.scaling not in SCALINGS:
      raise ValueError(f"protocol {self.name!r}: scaling {self.scaling!r}, expected one of {SCALINGS}")
    if self.scale_scope not in SCALE_SCOPES:
      raise ValueError(f"protocol {self.name!r}: scale_scope {self.scale_scope!r}, expected one of {SCALE_SCOPES}")
    if self.resize not in ("disparity", "depth"):
      raise ValueError(f"protocol {self.name!r}: resize {self.resize!r}, expected 'disparity' or 'depth'")
    if not 0 <= self.min_depth < self.max_depth:
      raise ValueError(f"protocol {self.name!r}: depth caps ({self.min_depth}, {self.max_depth}) must satisfy "
                       "0 <= min_depth < max_depth")
    if self.crop is not None:
      top, bottom, left, right = self.crop
      if not (0 <= top < bottom <= 1 and 0 <= left < right <= 1):
        raise ValueError(f"protocol {self.name!r}: crop {self.crop} must be fractions top < bottom, left < right "
                         "in [0, 1]")

  def valid_mask(self, gt):
    """gt [H, W] -> bool [H, W]: the pixels that count (depth caps and crop)."""
    mask = (gt > self.min_depth) & (gt < self.max_depth)
    if self.crop is not None:
      height, width = gt.shape
      top, bottom, left, right = self.crop
      inside = np.zeros_like(mask)
      inside[int(top * height):int(bottom * height), int(left * width):int(right * width)] = True
      mask &= inside
    return mask

  def to_dict(self) -> dict:
    return dataclasses.asdict(self)

  def describe(self) -> str:
    """One human-readable paragraph; every printed result starts with it."""
    scale = {"none": "no scaling", "median": "median scaling", "least_squares": "least-squares scaling"}[self.scaling]
    if self.scaling != "none":
      scale += f" per {self.scale_scope}"
    parts = [f"protocol {self.name}: valid {self.min_depth:g} < gt < {self.max_depth:g}", scale]
    if self.scale_factor != 1.0:
      parts.append(f"fixed factor {self.scale_factor:g} first")
    parts.append(f"clip to [{self.min_depth:g}, {self.max_depth:g}]" if self.clip else "no clipping")
    parts.append("disparity resized to gt size (bilinear) then inverted" if self.resize == "disparity"
                 else "depth resized to gt size (bilinear)")
    if self.crop is not None:
      parts.append(f"eval crop (top, bottom, left, right) = {self.crop}")
    text = "; ".join(parts)
    return text + (f". Note: {self.notes}" if self.notes else "")


PRESETS = {
    "scared_af": Protocol(
        name="scared_af", min_depth=1e-3, max_depth=150.0,
        notes="AF-SfMLearner evaluate_depth.py; gt in mm from scene_points Z (gt_depths.npz)."),
    "hamlyn_endodac": Protocol(
        name="hamlyn_endodac", min_depth=1e-3, max_depth=150.0,
        notes="EndoDAC evaluate_depth.py; rectified sequences > 13 are cropped to columns 180:590 by the Hamlyn "
              "loader (image and gt) before resizing; gt depth PNGs in mm."),
    "synthetic": Protocol(
        name="synthetic", min_depth=1.0, max_depth=300.0,
        notes="built-in synthetic endoscope, gt z-depth in mm (0 = invalid); caps above every rendered depth.",
        model_max_depth=100.0),
}
# A frame folder (a user's own scope) has no ground truth; its depth range is that of the real-tissue protocols.
DATASET_PROTOCOLS = {"synthetic": "synthetic", "scared": "scared_af", "hamlyn": "hamlyn_endodac",
                     "folder": "scared_af"}


def get_protocol(name: str, **overrides) -> Protocol:
  """A preset by name, with optional field overrides (``get_protocol('scared_af', scaling='none')``)."""
  if name not in PRESETS:
    raise ValueError(f"unknown protocol {name!r}; presets: {', '.join(PRESETS)}")
  return dataclasses.replace(PRESETS[name], **overrides) if overrides else PRESETS[name]


def protocol_for(dataset: str, name: str = "", **overrides) -> Protocol:
  """The protocol ``name``, or where it is empty the dataset's (``DATASET_PROTOCOLS``)."""
  if not name and dataset not in DATASET_PROTOCOLS:
    raise ValueError(f"dataset {dataset!r} has no default protocol; expected one of {', '.join(DATASET_PROTOCOLS)}")
  return get_protocol(name or DATASET_PROTOCOLS[dataset], **overrides)
