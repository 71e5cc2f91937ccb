"""Tiny stand-ins with the four networks' call signatures, for fast tests of the training logic (routing,
sharding, resume). They keep what the logic depends on: BatchNorm state, multi-scale sigmoid disparities,
a pose head, a sigmoid reflectance, a 3-value illumination head."""
import flax.linen as nn
import jax.numpy as jnp

from delightmono_jax.models import Networks


class _Features(nn.Module):
  channels: int = 4

  @nn.compact
  def __call__(self, x, train):
    x = nn.Conv(self.channels, (3, 3))(x)
    x = nn.BatchNorm(use_running_average=not train, momentum=0.9)(x)
    return nn.elu(x)


class TinyDepth(nn.Module):
  scales: tuple = (0, 1, 2, 3)

  @nn.compact
  def __call__(self, images, train):
    x = _Features()(images, train)
    out = {}
    for s in self.scales:
      pooled = nn.avg_pool(x, (2**s, 2**s), (2**s, 2**s)) if s else x
      out[s] = nn.sigmoid(nn.Conv(1, (3, 3), name=f"disp_{s}")(pooled))
    return out


class TinyPose(nn.Module):
  @nn.compact
  def __call__(self, pair, train):
    x = jnp.mean(_Features()(pair, train), axis=(1, 2))
    out = 0.01 * nn.Dense(6)(x)
    return out[:, :3], out[:, 3:]


class TinyReflectance(nn.Module):
  @nn.compact
  def __call__(self, images, train=False):
    return nn.sigmoid(nn.Conv(3, (3, 3))(images))


class TinyIllumination(nn.Module):
  @nn.compact
  def __call__(self, images, train):
    return nn.Dense(3)(jnp.mean(_Features()(images, train), axis=(1, 2)))


def tiny_networks(scales=(0, 1, 2, 3)) -> Networks:
  return Networks(depth=TinyDepth(tuple(scales)), pose=TinyPose(), reflectance=TinyReflectance(),
                  illumination=TinyIllumination())


def build_tiny_networks(model_cfg, remat: str = "none") -> Networks:
  """A stand-in for ``models.build_networks`` with its signature: the tiny networks at the config's scales
  (``remat`` changes nothing in them)."""
  del remat
  return tiny_networks(tuple(model_cfg.scales))
