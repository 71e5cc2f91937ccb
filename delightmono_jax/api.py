"""The Python API: a trained model from its workdir or checkpoint, and its maps for frames of any size.

  import delightmono_jax
  model = delightmono_jax.load_model("runs/quickstart")
  depth = model.predict(frame)["depth"]            # frame [H, W, 3] uint8 -> depth [H, W] float32

Frames are resized to the model's resolution as ``delightmono predict`` resizes them (``image_io.resize``), and the
maps come back at the frames' size the way ``predict`` writes them: the disparity upsampled bilinearly, then
inverted (Monodepth2's ``test_simple.py``); reflectance and light field upsampled bilinearly. Depth is in the
model's units (self-supervised: up to scale); the evaluation functions (``evaluate_depth``, ``protocol_for``) apply
a protocol's scaling against ground truth.
"""
from __future__ import annotations

import dataclasses
from typing import Iterable

import numpy as np

from delightmono_jax import config as config_lib
from delightmono_jax.data import image_io
from delightmono_jax.eval import inference
from delightmono_jax.train.checkpoint import restore_for_inference

OUTPUTS = inference.OUTPUTS          # ("depth", "reflectance", "illumination"): each runs its own network


@dataclasses.dataclass
class Model:
  """A trained model: ``config`` (the resolved config it was trained with) and ``variables`` (its four groups)."""
  config: config_lib.Config
  variables: dict
  source: str = "variables"
  _predictors: dict = dataclasses.field(default_factory=dict, repr=False)

  @property
  def resolution(self) -> tuple[int, int]:
    """(height, width) the networks run at."""
    return self.config.data.height, self.config.data.width

  def predict(self, images: np.ndarray, outputs: Iterable[str] = ("depth",), batch_size: int = 8,
              model_res: bool = False) -> dict[str, np.ndarray]:
    """Frames -> maps at the frames' size (``model_res``: at the model's).

    Args:
      images: one frame [H, W, 3] or frames [N, H, W, 3] of one size, RGB, uint8 or float in [0, 1].
      outputs: some of ``OUTPUTS``; only their networks run.
      batch_size: frames per network call (the last call is padded, so that one program serves every call).
    Returns:
      with "depth": "depth" and "disp" (its inverse) [(N,) H, W] float32; with "reflectance": R
      [(N,) H, W, 3]; with "illumination": the light field L [(N,) H, W]; a leading N only if ``images`` had one.
    """
    frames, single = _as_frames(images)
    if batch_size < 1:
      raise ValueError(f"batch_size {batch_size}: expected >= 1")
    wanted = tuple(n for n in OUTPUTS if n in set(outputs))
    unknown = sorted(set(outputs) - set(OUTPUTS))
    if unknown or not wanted:
      raise ValueError(f"outputs {tuple(outputs)}: expected some of {OUTPUTS}")
    predictor = self._predictor(wanted)
    height, width = self.resolution
    out_hw = (height, width) if model_res else frames.shape[1:3]
    chunk = min(batch_size, len(frames))
    maps: dict[str, list] = {}
    for start in range(0, len(frames), chunk):
      batch = np.stack([image_io.resize(f, height, width) for f in frames[start:start + chunk]])
      count = len(batch)
      batch = np.concatenate([batch, np.repeat(batch[-1:], chunk - count, 0)])
      for key, values in predictor(batch).items():
        if key == "depth":
          continue   # computed below from the upsampled disparity
        maps.setdefault(key, []).extend(image_io.resize_bilinear(np.asarray(v), *out_hw) for v in values[:count])
    result = {}
    if "depth" in wanted:
      result["disp"] = np.stack(maps["disp"]).astype(np.float32)[..., 0]
      result["depth"] = 1.0 / result["disp"]
    if "reflectance" in wanted:
      result["reflectance"] = np.stack(maps["reflectance"]).astype(np.float32)
    if "illumination" in wanted:
      result["illumination"] = np.stack(maps["light"]).astype(np.float32)[..., 0]
    return {k: v[0] for k, v in result.items()} if single else result

  def _predictor(self, outputs: tuple[str, ...]) -> inference.InferenceFn:
    if outputs not in self._predictors:
      self._predictors[outputs] = inference.make_predictor(self.config, self.variables, self.source, outputs)
    return self._predictors[outputs]


def _as_frames(images) -> tuple[np.ndarray, bool]:
  """-> (frames [N, H, W, 3] uint8 or float32 in [0, 1], whether one frame was given)."""
  frames = np.asarray(images)
  single = frames.ndim == 3
  if single:
    frames = frames[None]
  if frames.ndim != 4 or frames.shape[-1] != 3 or frames.shape[0] == 0:
    raise ValueError(f"images: got shape {np.shape(images)}, expected one RGB frame [H, W, 3] or frames "
                     "[N, H, W, 3] (N >= 1)")
  if frames.dtype == np.uint8:
    return frames, single
  if not np.issubdtype(frames.dtype, np.floating):
    raise ValueError(f"images: got dtype {frames.dtype}, expected uint8 (0-255) or float in [0, 1]")
  frames = frames.astype(np.float32)
  if not np.isfinite(frames).all() or frames.min() < 0.0 or frames.max() > 1.0:
    raise ValueError(f"images: float frames must be finite and in [0, 1] (got {np.nanmin(frames):.4g} to "
                     f"{np.nanmax(frames):.4g}); pass 0-255 data as uint8")
  return frames, single


def load_model(path: str) -> Model:
  """A training workdir (its latest checkpoint) or one checkpoint step directory -> :class:`Model`.

  Raises ValueError (``errors.UserError``) naming the checkpoint when it is missing, damaged (then naming the older
  step directories to pass instead) or written for another model config."""
  cfg, variables = restore_for_inference(path)
  return Model(config_lib.resolve(cfg), variables, source=f"checkpoint {str(path)!r}")
