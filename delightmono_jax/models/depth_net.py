"""The depth network: ResNet encoder + Monodepth2 depth decoder."""
from typing import Any

import flax.linen as nn
import jax.numpy as jnp

from delightmono_jax.models.depth_decoder import DepthDecoder
from delightmono_jax.models.resnet import ResNetEncoder

SIZE_MULTIPLE = 32


class DepthNet(nn.Module):
  """``__call__(images [B,H,W,3] in [0,1], train)`` -> ``{s: sigmoid disparity [B,H/2^s,W/2^s,1] float32}``.

  H and W must be multiples of 32: the decoder's x2 upsampling must meet the encoder's skips exactly (torch's
  Monodepth2 fails on the concatenation otherwise). ``remat``: the encoder's (``ResNetEncoder``).
  """
  num_layers: int = 18
  scales: tuple[int, ...] = (0, 1, 2, 3)
  dtype: Any = jnp.float32
  remat: str = "none"

  @nn.compact
  def __call__(self, images, train: bool):
    height, width = images.shape[1:3]
    if height % SIZE_MULTIPLE or width % SIZE_MULTIPLE:
      raise ValueError(f"DepthNet images: got height x width {height}x{width}; height and width must be "
                       f"multiples of {SIZE_MULTIPLE}")
    features = ResNetEncoder(self.num_layers, 1, self.dtype, self.remat, name="encoder")(images, train)
    return DepthDecoder(self.scales, self.dtype, name="decoder")(features)
