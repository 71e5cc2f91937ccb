"""Monodepth2's pose decoder (submodules ``squeeze``, ``pose_0..2`` = its ``net.0..3``)."""
from typing import Any

import flax.linen as nn
import jax.numpy as jnp

from delightmono_jax.models.layers import TORCH_CONV_INIT


class PoseDecoder(nn.Module):
  """``__call__(last_features)``: a list of ``num_input_features`` deepest encoder maps [B,h,w,C] ->
  ``(axisangle [B,F,3], translation [B,F,3])`` float32, F = ``num_frames_to_predict_for``.

  squeeze 1x1 -> 256 + ReLU on each, concat, 3x3 -> 256 + ReLU, 3x3 -> 256 + ReLU, 1x1 -> 6F, mean over the
  pixels, times ``scale``.
  """
  num_input_features: int = 1
  num_frames_to_predict_for: int = 2
  scale: float = 0.01
  dtype: Any = jnp.float32

  def _conv(self, features, kernel, name):
    pad = kernel // 2
    return nn.Conv(features, (kernel, kernel), padding=((pad, pad), (pad, pad)), kernel_init=TORCH_CONV_INIT,
                   dtype=self.dtype, param_dtype=jnp.float32, name=name)

  @nn.compact
  def __call__(self, last_features):
    if len(last_features) != self.num_input_features:
      raise ValueError(f"PoseDecoder: got {len(last_features)} feature maps, expected "
                       f"num_input_features={self.num_input_features}")
    squeeze = self._conv(256, 1, "squeeze")
    x = jnp.concatenate([nn.relu(squeeze(f)) for f in last_features], axis=-1)
    x = nn.relu(self._conv(256, 3, "pose_0")(x))
    x = nn.relu(self._conv(256, 3, "pose_1")(x))
    x = self._conv(6 * self.num_frames_to_predict_for, 1, "pose_2")(x)
    out = self.scale * jnp.mean(x.astype(jnp.float32), axis=(1, 2))
    out = out.reshape(-1, self.num_frames_to_predict_for, 6)
    return out[..., :3], out[..., 3:]
