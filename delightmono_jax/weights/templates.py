"""Abstract variable shapes of the networks (jax.eval_shape: nothing is computed)."""
import functools

import jax
import jax.numpy as jnp

from delightmono_jax.models import DepthNet, PoseNet, ResNetEncoder

_SIZE = 64   # any multiple of 32: variable shapes do not depend on the image size


def _shapes(module, channels: int) -> dict:
  images = jax.ShapeDtypeStruct((1, _SIZE, _SIZE, channels), jnp.float32)
  return jax.eval_shape(functools.partial(module.init, train=False), jax.random.key(0), images)


def resnet_template(num_layers: int, num_input_images: int = 1) -> dict:
  return _shapes(ResNetEncoder(num_layers, num_input_images), 3 * num_input_images)


def depth_decoder_template(num_layers: int, scales: tuple[int, ...]) -> dict:
  return {"params": _shapes(DepthNet(num_layers, tuple(scales)), 3)["params"]["decoder"]}


def pose_decoder_template(num_layers: int) -> dict:
  return {"params": _shapes(PoseNet(num_layers), 6)["params"]["decoder"]}
