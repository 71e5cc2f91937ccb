"""A tiny config, batch and network set shared by the training tests."""
import dataclasses

import jax
import numpy as np

from delightmono_jax import config as config_lib
from delightmono_jax.models import init_variables
from tests.tiny_networks import tiny_networks

H, W = 32, 32


def tiny_config(**loss_overrides) -> config_lib.Config:
  cfg = config_lib.Config()
  return config_lib.resolve(dataclasses.replace(cfg, loss=dataclasses.replace(cfg.loss, **loss_overrides),
                                                data=dataclasses.replace(cfg.data, height=H, width=W),
                                                train=dataclasses.replace(cfg.train, batch_size=4)))


def random_batch(batch_size=4, seed=0) -> dict:
  rng = np.random.default_rng(seed)
  base = rng.integers(0, 256, size=(batch_size, 1, H + 4, W + 4, 3)).astype(np.float32)
  # neighbouring frames are shifted crops of one texture, so warps have something to explain
  frames = np.concatenate([base[:, :, 2:2 + H, 2:2 + W], base[:, :, 1:1 + H, 2:2 + W], base[:, :, 3:3 + H, 2:2 + W]],
                          axis=1)
  images = frames.astype(np.uint8)
  jitter = np.clip(frames * 1.1, 0, 255).astype(np.uint8)
  K = np.tile(np.array([[0.82 * W, 0, 0.5 * W], [0, 1.02 * H, 0.5 * H], [0, 0, 1]], np.float32), (batch_size, 1, 1))
  return {"images": images, "images_aug": jitter, "K": K}


def tiny_setup(seed=0, **loss_overrides):
  cfg = tiny_config(**loss_overrides)
  networks = tiny_networks(cfg.model.scales)
  variables = init_variables(networks, jax.random.PRNGKey(seed), H, W)
  return cfg, networks, variables
