"""Depth Anything's DPT decoder: reassemble the transformer's four feature maps into a pyramid, fuse it coarse to
fine, and either Depth Anything's relative-depth head or EndoDAC's four sigmoid-disparity heads for self-supervision.

Submodule names follow the original Depth Anything ``DPTHead`` (``projects_i``, ``resize_layers_i``,
``layer{i}_rn``, ``refinenet{i}`` with ``resConfUnit{1,2}`` and ``out_conv``, ``output_conv1``/``output_conv2_*``,
EndoDAC's ``conv_depth_{i}``); ``weights/depth_anything.py`` maps them to both checkpoint namings.
"""
from typing import Any

import flax.linen as nn
import jax.numpy as jnp

from delightmono_jax.ops.resize import resize_bilinear_align_corners

REASSEMBLE_FACTORS = (4, 2, 1, 0.5)   # the four feature maps' resize, finest first


def _conv(features, kernel, dtype, name, bias=True, stride=1):
  pad = kernel // 2
  return nn.Conv(features, (kernel, kernel), (stride, stride), padding=((pad, pad), (pad, pad)), use_bias=bias,
                 dtype=dtype, param_dtype=jnp.float32, name=name)


class PatchUpsample(nn.Module):
  """torch ``ConvTranspose2d(kernel_size=k, stride=k)``: each input pixel paints a k x k block. Param ``kernel``
  ``[k, k, out, in]`` (torch's ``[in, out, k, k]`` in the axis order ``weights.convert`` gives conv kernels)."""
  features: int
  factor: int
  dtype: Any = jnp.float32

  @nn.compact
  def __call__(self, x):
    k = self.factor
    kernel = self.param("kernel", nn.initializers.lecun_normal(), (k, k, self.features, x.shape[-1]), jnp.float32)
    bias = self.param("bias", nn.initializers.zeros, (self.features,), jnp.float32)
    batch, height, width, _ = x.shape
    y = jnp.einsum("bhwc,ijoc->bhiwjo", x, kernel.astype(self.dtype))
    return y.reshape(batch, height * k, width * k, self.features) + bias.astype(self.dtype)


class ResidualConvUnit(nn.Module):
  """Pre-activation residual unit: ``x + conv2(relu(conv1(relu(x))))``, 3x3 convs with bias."""
  dtype: Any = jnp.float32

  @nn.compact
  def __call__(self, x):
    features = x.shape[-1]
    y = _conv(features, 3, self.dtype, "conv1")(nn.relu(x))
    return x + _conv(features, 3, self.dtype, "conv2")(nn.relu(y))


class FusionBlock(nn.Module):
  """``(x, skip)`` -> ``out_conv(upsample(resConfUnit2(x + resConfUnit1(skip))))``; the upsampling is bilinear with
  aligned corners, to ``size`` or (None) x2."""
  dtype: Any = jnp.float32

  @nn.compact
  def __call__(self, x, skip=None, size=None):
    if skip is not None:
      x = x + ResidualConvUnit(self.dtype, name="resConfUnit1")(skip)
    x = ResidualConvUnit(self.dtype, name="resConfUnit2")(x)
    height, width = size if size is not None else (2 * x.shape[1], 2 * x.shape[2])
    x = resize_bilinear_align_corners(x, height, width)
    return _conv(x.shape[-1], 1, self.dtype, "out_conv")(x)


class DPTNeck(nn.Module):
  """``features``: 4 maps ``[B, h, w, dim]`` of the patch grid -> the fused pyramid ``(path_1, .., path_4)``,
  ``features_dim`` channels at 8h, 4h, 2h and h (the reassembled maps are at 4h, 2h, h and h/2; each fusion block
  brings its result to the next finer map's size, the last one doubles it). h and w must be even."""
  out_channels: tuple[int, ...] = (96, 192, 384, 768)
  features_dim: int = 128
  dtype: Any = jnp.float32

  @nn.compact
  def __call__(self, features):
    if len(features) != 4 or len(self.out_channels) != 4:
      raise ValueError(f"DPTNeck: got {len(features)} feature maps and out_channels {self.out_channels}; both must "
                       "have 4 entries")
    layers = []
    for i, (x, channels, factor) in enumerate(zip(features, self.out_channels, REASSEMBLE_FACTORS)):
      x = _conv(channels, 1, self.dtype, f"projects_{i}")(x)
      if factor > 1:
        x = PatchUpsample(channels, factor, self.dtype, name=f"resize_layers_{i}")(x)
      elif factor < 1:
        x = _conv(channels, 3, self.dtype, f"resize_layers_{i}", stride=2)(x)
      layers.append(_conv(self.features_dim, 3, self.dtype, f"layer{i + 1}_rn", bias=False)(x))
    size = lambda x: x.shape[1:3]
    path_4 = FusionBlock(self.dtype, name="refinenet4")(layers[3], size=size(layers[2]))
    path_3 = FusionBlock(self.dtype, name="refinenet3")(path_4, layers[2], size=size(layers[1]))
    path_2 = FusionBlock(self.dtype, name="refinenet2")(path_3, layers[1], size=size(layers[0]))
    path_1 = FusionBlock(self.dtype, name="refinenet1")(path_2, layers[0])
    return path_1, path_2, path_3, path_4


class RelativeDepthHead(nn.Module):
  """Depth Anything's head on ``path_1``: 3x3 conv to half the channels, bilinear (aligned corners) to ``size``,
  3x3 conv to ``hidden``, ReLU, 1x1 conv to 1, ReLU -> ``[B, H, W]`` relative inverse depth, float32."""
  hidden: int = 32
  dtype: Any = jnp.float32

  @nn.compact
  def __call__(self, path_1, size):
    x = _conv(path_1.shape[-1] // 2, 3, self.dtype, "output_conv1")(path_1)
    x = resize_bilinear_align_corners(x, *size)
    x = nn.relu(_conv(self.hidden, 3, self.dtype, "output_conv2_0")(x))
    return nn.relu(_conv(1, 1, self.dtype, "output_conv2_2")(x))[..., 0].astype(jnp.float32)


class DisparityHead(nn.Module):
  """EndoDAC's ``HeadDepth`` with a sigmoid: 3x3 conv to half the channels, bilinear x2 (aligned corners), 3x3 conv
  to 32, ReLU, 1x1 conv to 1, sigmoid -> ``[B, 2h, 2w, 1]`` float32."""
  dtype: Any = jnp.float32

  @nn.compact
  def __call__(self, x):
    x = _conv(x.shape[-1] // 2, 3, self.dtype, "conv0")(x)
    x = resize_bilinear_align_corners(x, 2 * x.shape[1], 2 * x.shape[2])
    x = nn.relu(_conv(32, 3, self.dtype, "conv1")(x))
    return nn.sigmoid(_conv(1, 1, self.dtype, "conv2")(x).astype(jnp.float32))
