"""The four networks of DeLightMono, built from the model config, with their variables as four groups."""
from typing import NamedTuple

import flax.linen as nn
import jax
import jax.numpy as jnp

from delightmono_jax.models.depth_net import DepthNet
from delightmono_jax.models.illumination_net import IlluminationNet
from delightmono_jax.models.layers import check_remat_policy, parse_dtype
from delightmono_jax.models.pose_net import PoseNet
from delightmono_jax.models.reflectance_net import ReflectanceNet
from delightmono_jax.models.vit_depth_net import ViTDepthNet

GROUPS = ("depth", "pose", "reflectance", "illumination")


class Networks(NamedTuple):
  depth: nn.Module
  pose: nn.Module
  reflectance: nn.Module
  illumination: nn.Module


def build_networks(model_cfg, remat: str = "none") -> Networks:
  """``model_cfg``: ``config.ModelConfig`` (depth backbone, layers, scales, pose_scale, dtype, vit). ``remat``
  (``train.remat``): the ``layers.REMAT_POLICIES`` policy of the encoders' residual or transformer blocks and the
  reflectance net's layers; it changes the training step's memory and time, not the parameters or the outputs."""
  dtype = parse_dtype(model_cfg.dtype)
  check_remat_policy(remat)
  if model_cfg.depth_backbone == "vit":
    depth = ViTDepthNet(model_cfg.vit, tuple(model_cfg.scales), dtype, remat)
  else:
    depth = DepthNet(model_cfg.depth_layers, tuple(model_cfg.scales), dtype, remat)
  return Networks(
      depth=depth,
      pose=PoseNet(model_cfg.pose_layers, model_cfg.pose_scale, dtype, remat),
      reflectance=ReflectanceNet(dtype=dtype, channels=model_cfg.reflectance_channels,
                                 num_layers=model_cfg.reflectance_layers, remat=remat),
      illumination=IlluminationNet(model_cfg.illumination_layers, dtype, remat))


def init_variables(networks: Networks, rng, height: int, width: int) -> dict:
  """-> ``{group: {'params': ..., 'batch_stats': ...}}`` for the four groups (reflectance: params only);
  plain nested dicts of float32 arrays. Shapes do not depend on ``height``/``width`` (which must suit DepthNet)."""
  images = jnp.zeros((1, height, width, 3), jnp.float32)
  pair = jnp.zeros((1, height, width, 6), jnp.float32)
  inputs = {"depth": images, "pose": pair, "reflectance": images, "illumination": images}
  rngs = dict(zip(GROUPS, jax.random.split(rng, len(GROUPS))))
  return {group: jax.jit(getattr(networks, group).init, static_argnames="train")(rngs[group], inputs[group],
                                                                                  train=False)
          for group in GROUPS}
