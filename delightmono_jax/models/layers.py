"""Small layers shared by the networks: torch-style initialisers, padded convolutions, nearest upsampling."""
from typing import Any

import flax.linen as nn
import jax.numpy as jnp

# torchvision's ResNet init: kaiming_normal_(mode="fan_out", nonlinearity="relu") (jax "normal" is untruncated).
KAIMING_FAN_OUT = nn.initializers.variance_scaling(2.0, "fan_out", "normal")
# torch.nn.Conv2d's default init (kaiming_uniform_ with a=sqrt(5)): U(-1/sqrt(fan_in), 1/sqrt(fan_in)).
TORCH_CONV_INIT = nn.initializers.variance_scaling(1.0 / 3.0, "fan_in", "uniform")


def parse_dtype(name: str) -> Any:
  """``"float32"`` or ``"bfloat16"`` (ModelConfig.dtype) -> the jnp dtype used for compute."""
  dtypes = {"float32": jnp.float32, "bfloat16": jnp.bfloat16}
  if name not in dtypes:
    raise ValueError(f"model.dtype: got {name!r}, expected one of {sorted(dtypes)}")
  return dtypes[name]


class PaddedConv(nn.Module):
  """Same-size convolution whose border is padded by ``mode`` (jnp.pad: "reflect" = torch ReflectionPad2d,
  "edge" = torch padding_mode="replicate") instead of zeros; odd ``kernel_size``; [B,H,W,C] -> [B,H,W,F]."""
  features: int
  kernel_size: int = 3
  mode: str = "reflect"
  dtype: Any = jnp.float32

  @nn.compact
  def __call__(self, x):
    p = self.kernel_size // 2
    x = jnp.pad(x, ((0, 0), (p, p), (p, p), (0, 0)), mode=self.mode)
    return nn.Conv(self.features, (self.kernel_size, self.kernel_size), padding="VALID",
                   kernel_init=TORCH_CONV_INIT, dtype=self.dtype, param_dtype=jnp.float32, name="conv")(x)


def upsample_nearest(x):
  """Nearest-neighbour x2 upsampling (torch F.interpolate(scale_factor=2, mode="nearest")): [B,H,W,C] ->
  [B,2H,2W,C]."""
  return jnp.repeat(jnp.repeat(x, 2, axis=1), 2, axis=2)
