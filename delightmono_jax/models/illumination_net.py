"""The illumination network: ResNet regression of the light field's raw parameters."""
from typing import Any

import flax.linen as nn
import jax.numpy as jnp

from delightmono_jax.models.resnet import ResNetEncoder


class IlluminationNet(nn.Module):
  """``__call__(images [B,H,W,3] in [0,1], train)`` -> raw ``(a, bx, by)`` [B,3] float32: global average pool
  of the deepest ResNet features + a dense layer. ``ops.illumination.light_params`` maps them to
  ``(theta, center)``. ``remat``: the encoder's (``ResNetEncoder``)."""
  num_layers: int = 18
  dtype: Any = jnp.float32
  remat: str = "none"

  @nn.compact
  def __call__(self, images, train: bool):
    features = ResNetEncoder(self.num_layers, 1, self.dtype, self.remat, name="encoder")(images, train)
    pooled = jnp.mean(features[-1], axis=(1, 2))
    raw = nn.Dense(3, dtype=self.dtype, param_dtype=jnp.float32, name="head")(pooled)
    return raw.astype(jnp.float32)
