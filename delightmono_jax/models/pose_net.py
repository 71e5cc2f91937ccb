"""The pose network: 6-channel ResNet encoder + Monodepth2 pose decoder ("pairs" mode)."""
from typing import Any

import flax.linen as nn
import jax.numpy as jnp

from delightmono_jax.models.pose_decoder import PoseDecoder
from delightmono_jax.models.resnet import ResNetEncoder


class PoseNet(nn.Module):
  """``__call__(pair [B,H,W,6] in [0,1], the earlier frame's 3 channels first, train)`` ->
  ``(axisangle [B,3], translation [B,3])`` float32.

  As in Monodepth2, the decoder predicts 2 frames and the first is used. ``remat``: the encoder's
  (``ResNetEncoder``).
  """
  num_layers: int = 18
  scale: float = 0.01
  dtype: Any = jnp.float32
  remat: str = "none"

  @nn.compact
  def __call__(self, pair, train: bool):
    features = ResNetEncoder(self.num_layers, 2, self.dtype, self.remat, name="encoder")(pair, train)
    axisangle, translation = PoseDecoder(1, 2, self.scale, self.dtype, name="decoder")([features[-1]])
    return axisangle[:, 0], translation[:, 0]
