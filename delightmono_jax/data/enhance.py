"""Image enhancement before the networks (``data.enhance``): the paper's Table 1 baselines CLAHE, LIME and SCI, as
a preprocessing of every frame in training, validation, ``evaluate`` and ``predict`` alike, so that the losses
compare enhanced frames. Frames are enhanced at the model's resolution, after the dataset's crop and resize and
before augmentation; 8-bit in, 8-bit out."""
import functools

import jax
import numpy as np

from delightmono_jax.ops.clahe import clahe
from delightmono_jax.ops.lime import lime

METHODS = ("none", "clahe", "lime", "sci")


class Enhancer:
  """``enhancer(frames)``: uint8 RGB [..., H, W, 3] -> uint8 of the same shape (float frames in [0, 1] are
  quantised to 8 bits first). ``describe()`` names the method and its parameters."""

  def __init__(self, method: str, per_batch, parameters: dict):
    self.method, self._per_batch, self.parameters = method, per_batch, parameters

  def __call__(self, frames: np.ndarray) -> np.ndarray:
    frames = np.asarray(frames)
    if frames.dtype != np.uint8:
      frames = _to_uint8(frames)
    if frames.shape[-1] != 3:
      raise ValueError(f"enhance ({self.method}): expected RGB frames [..., H, W, 3], got shape {frames.shape}")
    flat = frames.reshape(-1, *frames.shape[-3:])
    return self._per_batch(flat).reshape(frames.shape)

  def describe(self) -> str:
    return f"{self.method} ({', '.join(f'{k} {v}' for k, v in self.parameters.items())})"


def _to_uint8(images) -> np.ndarray:
  return np.round(np.clip(np.asarray(images), 0.0, 1.0) * 255.0).astype(np.uint8)


def _each(function):
  return lambda frames: np.stack([function(f) for f in frames])


@functools.lru_cache(maxsize=4)
def _sci_program(path: str):
  from delightmono_jax.models import sci
  from delightmono_jax.weights import enhancer_file
  variables, _ = enhancer_file.load(path)
  device_variables = jax.device_put(variables)
  apply = jax.jit(sci.enhance)
  return lambda frames: _to_uint8(apply(device_variables, frames.astype(np.float32) / 255.0))


def from_config(data_cfg) -> Enhancer | None:
  """``config.DataConfig`` -> its enhancer, or None for ``data.enhance = "none"``."""
  method = data_cfg.enhance
  if method == "none":
    return None
  if method == "clahe":
    clip_limit, tiles = data_cfg.clahe_clip_limit, data_cfg.clahe_tiles
    return Enhancer(method, _each(lambda f: clahe(f, clip_limit, tiles)),
                    {"clip_limit": clip_limit, "tiles": f"{tiles}x{tiles}"})
  if method == "lime":
    alpha, gamma, sigma = data_cfg.lime_alpha, data_cfg.lime_gamma, data_cfg.lime_sigma
    return Enhancer(method, _each(lambda f: _to_uint8(lime(f.astype(np.float32) / 255.0, alpha, gamma, sigma)[0])),
                    {"alpha": alpha, "gamma": gamma, "sigma": sigma})
  if method == "sci":
    if not data_cfg.sci_weights:
      raise ValueError("data.enhance='sci' needs data.sci_weights: the file `delightmono train-enhancer --method sci` "
                       "writes")
    return Enhancer(method, _sci_program(str(data_cfg.sci_weights)), {"weights": data_cfg.sci_weights})
  raise ValueError(f"data.enhance: got {method!r}, expected one of {', '.join(METHODS)}")
