"""Monodepth2's depth decoder.

Submodules ``upconv_{i}_{j}`` and ``dispconv_{s}`` are Monodepth2's ``convs[("upconv", i, j)]`` and
``convs[("dispconv", s)]``; ``weights.depth_decoder_from_monodepth2`` maps them to the ``decoder.{k}`` indices
of its ModuleList.
"""
from typing import Any

import flax.linen as nn
import jax.numpy as jnp

from delightmono_jax.models.layers import PaddedConv, upsample_nearest

DECODER_CHANNELS = (16, 32, 64, 128, 256)


class ConvBlock(nn.Module):
  """Reflection-padded 3x3 conv + ELU (Monodepth2 ConvBlock)."""
  features: int
  dtype: Any = jnp.float32

  @nn.compact
  def __call__(self, x):
    return nn.elu(PaddedConv(self.features, 3, "reflect", self.dtype, name="conv")(x))


class DepthDecoder(nn.Module):
  """``__call__(features)``: the encoder's 5 maps (finest first, level i at H/2^(i+1)) ->
  ``{s: sigmoid disparity [B, H/2^s, W/2^s, 1] float32}`` for s in ``scales``.

  Each level i = 4..0: upconv_i_0, nearest x2 up, concat the skip features[i-1] (i > 0), upconv_i_1.
  """
  scales: tuple[int, ...] = (0, 1, 2, 3)
  dtype: Any = jnp.float32

  @nn.compact
  def __call__(self, features):
    if len(features) != 5:
      raise ValueError(f"DepthDecoder: got {len(features)} feature maps, expected the encoder's 5")
    bad = [s for s in self.scales if s not in range(5)]
    if bad:
      raise ValueError(f"DepthDecoder scales: got {self.scales}, expected values in 0..4")
    outputs = {}
    x = features[-1]
    for i in range(4, -1, -1):
      x = ConvBlock(DECODER_CHANNELS[i], self.dtype, name=f"upconv_{i}_0")(x)
      x = upsample_nearest(x)
      if i > 0:
        x = jnp.concatenate([x, features[i - 1].astype(x.dtype)], axis=-1)
      x = ConvBlock(DECODER_CHANNELS[i], self.dtype, name=f"upconv_{i}_1")(x)
      if i in self.scales:
        logits = PaddedConv(1, 3, "reflect", self.dtype, name=f"dispconv_{i}")(x)
        outputs[i] = nn.sigmoid(logits.astype(jnp.float32))
    return outputs
