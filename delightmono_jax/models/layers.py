"""Small layers shared by the networks: torch-style initialisers, batch norm, padded convolutions, nearest
upsampling, rematerialisation (the encoders' max pool is ``xla_cpu.max_pool_3x3_stride2``)."""
from typing import Any

import flax.linen as nn
import jax
import jax.numpy as jnp

from delightmono_jax.xla_cpu import batch_norm_train, pad_spatial

# torchvision's ResNet init: kaiming_normal_(mode="fan_out", nonlinearity="relu") (jax "normal" is untruncated).
KAIMING_FAN_OUT = nn.initializers.variance_scaling(2.0, "fan_out", "normal")
# torch.nn.Conv2d's default init (kaiming_uniform_ with a=sqrt(5)): U(-1/sqrt(fan_in), 1/sqrt(fan_in)).
TORCH_CONV_INIT = nn.initializers.variance_scaling(1.0 / 3.0, "fan_in", "uniform")


DTYPES = {"float32": jnp.float32, "bfloat16": jnp.bfloat16}


def parse_dtype(name: str) -> Any:
  """``"float32"`` or ``"bfloat16"`` (ModelConfig.dtype) -> the jnp dtype used for compute."""
  if name not in DTYPES:
    raise ValueError(f"model.dtype: got {name!r}, expected one of {sorted(DTYPES)}")
  return DTYPES[name]


# train.remat: "none", or the jax.checkpoint policy of each rematerialised block (docs/networks.md, "Memory").
REMAT_POLICIES = ("none", "nothing_saveable", "dots_saveable")


def check_remat_policy(policy: str) -> None:
  if policy not in REMAT_POLICIES:
    raise ValueError(f"remat policy {policy!r}: expected one of {REMAT_POLICIES}")


def rematerialised(target, policy: str, static_argnums=()):
  """``target`` (a Module class, or a function whose first argument is a module) under ``nn.remat`` with
  ``jax.checkpoint_policies.<policy>``: its activations are recomputed in the backward pass instead of kept
  (``dots_saveable``: the convolutions' outputs are kept, the rest recomputed). ``"none"``: ``target`` itself.
  Parameter names and values are the same either way."""
  check_remat_policy(policy)
  if policy == "none":
    return target
  return nn.remat(target, policy=getattr(jax.checkpoint_policies, policy), static_argnums=static_argnums)


class BatchNorm(nn.Module):
  """torch ``BatchNorm2d`` on ``[..., C]``: params ``scale``/``bias``, statistics ``mean``/``var`` (flax's names).

  Statistics and normalisation in float32, output in ``dtype``. Training mode normalises by the batch's biased
  variance and moves the running variance towards the unbiased one, as torch does; ``momentum`` is flax's
  (0.9 == torch's 0.1).
  """
  use_running_average: bool
  momentum: float = 0.9
  epsilon: float = 1e-5
  dtype: Any = jnp.float32

  @nn.compact
  def __call__(self, x):
    channels = x.shape[-1]
    scale = self.param("scale", nn.initializers.ones, (channels,), jnp.float32)
    bias = self.param("bias", nn.initializers.zeros, (channels,), jnp.float32)
    running_mean = self.variable("batch_stats", "mean", jnp.zeros, (channels,), jnp.float32)
    running_var = self.variable("batch_stats", "var", jnp.ones, (channels,), jnp.float32)
    x = x.astype(jnp.float32)
    if self.use_running_average:
      y = (x - running_mean.value) * (jax.lax.rsqrt(running_var.value + self.epsilon) * scale) + bias
      return y.astype(self.dtype)
    y, mean, var = batch_norm_train(x, scale, bias, self.epsilon)
    if not self.is_initializing():
      n = x.size // channels
      running_mean.value = self.momentum * running_mean.value + (1 - self.momentum) * mean
      running_var.value = self.momentum * running_var.value + (1 - self.momentum) * var * (n / max(n - 1, 1))
    return y.astype(self.dtype)


class PaddedConv(nn.Module):
  """Same-size convolution whose border is padded by ``mode`` (``xla_cpu.pad_spatial``: "reflect" = torch
  ReflectionPad2d, "edge" = torch padding_mode="replicate") instead of zeros; odd ``kernel_size``;
  [B,H,W,C] -> [B,H,W,F]."""
  features: int
  kernel_size: int = 3
  mode: str = "reflect"
  dtype: Any = jnp.float32

  @nn.compact
  def __call__(self, x):
    x = pad_spatial(x, self.kernel_size // 2, self.mode)
    return nn.Conv(self.features, (self.kernel_size, self.kernel_size), padding="VALID",
                   kernel_init=TORCH_CONV_INIT, dtype=self.dtype, param_dtype=jnp.float32, name="conv")(x)


def upsample_nearest(x):
  """Nearest-neighbour x2 upsampling (torch F.interpolate(scale_factor=2, mode="nearest")): [B,H,W,C] ->
  [B,2H,2W,C]."""
  return jnp.repeat(jnp.repeat(x, 2, axis=1), 2, axis=2)
