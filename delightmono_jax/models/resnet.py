"""torchvision's ResNet (v1.5: stride in the 3x3 conv) as a 5-level feature encoder, as Monodepth2 uses it.

Submodule names mirror torchvision's state-dict names (``layer1_0/downsample_0`` <-> ``layer1.0.downsample.0``),
so ``weights.resnet_from_torchvision`` converts 1:1. Paddings are torch's, written out (never "SAME"), so any
input size gives torch's output sizes (each stride-2 stage: ceil(n/2)).
"""
from typing import Any

import flax.linen as nn
import jax.numpy as jnp

from delightmono_jax.models.layers import KAIMING_FAN_OUT, BatchNorm, rematerialised
from delightmono_jax.xla_cpu import max_pool_3x3_stride2

# num_layers -> (bottleneck block?, blocks per stage)
ARCHITECTURES = {18: (False, (2, 2, 2, 2)), 34: (False, (3, 4, 6, 3)), 50: (True, (3, 4, 6, 3))}
IMAGE_MEAN = 0.45
IMAGE_STD = 0.225


def check_num_layers(num_layers: int) -> None:
  if num_layers not in ARCHITECTURES:
    raise ValueError(f"ResNet num_layers: got {num_layers!r}, expected one of {sorted(ARCHITECTURES)}")


def encoder_channels(num_layers: int) -> tuple[int, ...]:
  """Channels of the 5 feature maps: (64, 64, 128, 256, 512), x4 after the stem for ResNet-50."""
  check_num_layers(num_layers)
  expansion = 4 if ARCHITECTURES[num_layers][0] else 1
  return (64,) + tuple(c * expansion for c in (64, 128, 256, 512))


def _conv(features, kernel, stride, name, dtype):
  pad = kernel // 2
  return nn.Conv(features, (kernel, kernel), strides=(stride, stride), padding=((pad, pad), (pad, pad)),
                 use_bias=False, kernel_init=KAIMING_FAN_OUT, dtype=dtype, param_dtype=jnp.float32, name=name)


def _batch_norm(train, name, dtype):
  return BatchNorm(use_running_average=not train, dtype=dtype, name=name)


class ResidualBlock(nn.Module):
  """torchvision BasicBlock (two 3x3) or Bottleneck (1x1, 3x3 with the stride, 1x1 to 4x planes)."""
  planes: int
  stride: int = 1
  bottleneck: bool = False
  dtype: Any = jnp.float32

  @nn.compact
  def __call__(self, x, train: bool):
    if self.bottleneck:
      convs = [(self.planes, 1, 1), (self.planes, 3, self.stride), (4 * self.planes, 1, 1)]
    else:
      convs = [(self.planes, 3, self.stride), (self.planes, 3, 1)]
    out = x
    for i, (features, kernel, stride) in enumerate(convs, start=1):
      out = _conv(features, kernel, stride, f"conv{i}", self.dtype)(out)
      out = _batch_norm(train, f"bn{i}", self.dtype)(out)
      if i < len(convs):
        out = nn.relu(out)
    identity = x
    if self.stride != 1 or x.shape[-1] != convs[-1][0]:
      identity = _conv(convs[-1][0], 1, self.stride, "downsample_0", self.dtype)(x)
      identity = _batch_norm(train, "downsample_1", self.dtype)(identity)
    return nn.relu(out + identity)


class ResNetEncoder(nn.Module):
  """ResNet-18/34/50 encoder.

  ``__call__(images [B,H,W,3*num_input_images] in [0,1], train)`` -> 5 feature maps, NHWC, in ``dtype``:
  relu(bn1(conv1)) at H/2, then layer1..layer4 at H/4, H/8, H/16, H/32 (ceil at each halving), with channels
  ``encoder_channels(num_layers)``. Images are normalised ``(x - 0.45) / 0.225`` first, as in Monodepth2.
  ``remat``: a ``layers.REMAT_POLICIES`` policy for each residual block (training memory; same outputs).
  """
  num_layers: int = 18
  num_input_images: int = 1
  dtype: Any = jnp.float32
  remat: str = "none"

  @nn.compact
  def __call__(self, images, train: bool):
    check_num_layers(self.num_layers)
    if images.ndim != 4 or images.shape[-1] != 3 * self.num_input_images:
      raise ValueError(f"ResNetEncoder input: got shape {images.shape}, expected [B,H,W,"
                       f"{3 * self.num_input_images}] ({self.num_input_images} RGB image(s))")
    bottleneck, blocks = ARCHITECTURES[self.num_layers]
    # (self, x, train): train is static
    residual_block = rematerialised(ResidualBlock, self.remat, static_argnums=(2,))
    x = (images.astype(jnp.float32) - IMAGE_MEAN) / IMAGE_STD
    x = _conv(64, 7, 2, "conv1", self.dtype)(x)
    x = nn.relu(_batch_norm(train, "bn1", self.dtype)(x))
    features = [x]
    x = max_pool_3x3_stride2(x)
    for stage, (planes, num_blocks) in enumerate(zip((64, 128, 256, 512), blocks), start=1):
      for b in range(num_blocks):
        stride = 2 if stage > 1 and b == 0 else 1
        x = residual_block(planes, stride, bottleneck, self.dtype, name=f"layer{stage}_{b}")(x, train)
      features.append(x)
    return features
