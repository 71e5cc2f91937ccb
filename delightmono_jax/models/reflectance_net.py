"""The reflectance network: RetinexNet's decomposition net, reflectance output only."""
from typing import Any

import flax.linen as nn
import jax.numpy as jnp

from delightmono_jax.models.layers import PaddedConv, rematerialised


def _conv_relu(conv, x):
  return nn.relu(conv(x))


class ReflectanceNet(nn.Module):
  """``__call__(images [B,H,W,3] in [0,1], train=False)`` -> reflectance R [B,H,W,3] in (0,1) float32.

  Input ``concat(max_c(I), I)`` (4 channels); 9x9 conv to ``channels`` (no activation); ``num_layers`` 3x3
  conv + ReLU; 3x3 conv to 3; sigmoid. Every conv pads by replication. RetinexNet's 4th output channel (its
  illumination) is dropped: here L comes from the light field. No BatchNorm, so ``train`` changes nothing.
  ``remat``: a ``layers.REMAT_POLICIES`` policy for each 3x3 conv + ReLU (training memory; same outputs).
  """
  dtype: Any = jnp.float32
  channels: int = 64
  num_layers: int = 5
  remat: str = "none"

  @nn.compact
  def __call__(self, images, train: bool = False):
    del train
    x = jnp.concatenate([jnp.max(images, axis=-1, keepdims=True), images], axis=-1)
    x = PaddedConv(self.channels, 9, "edge", self.dtype, name="conv0")(x)
    conv_relu = rematerialised(_conv_relu, self.remat)
    for i in range(self.num_layers):
      x = conv_relu(PaddedConv(self.channels, 3, "edge", self.dtype, name=f"convs_{i}"), x)
    x = PaddedConv(3, 3, "edge", self.dtype, name="recon")(x)
    return nn.sigmoid(x.astype(jnp.float32))
