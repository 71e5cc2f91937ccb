"""The README's main job: the full DeLightMono model on the built-in synthetic endoscope, small enough to train for
a few minutes on a laptop CPU (128x160, batch 4, a bounded number of steps), ending with the test evaluation."""
import dataclasses

from delightmono_jax import config


def get_config() -> config.Config:
  cfg = config.from_file("delightmono_r18")
  return dataclasses.replace(
      cfg, name="quickstart",
      data=dataclasses.replace(cfg.data, height=128, width=160),
      train=dataclasses.replace(cfg.train, batch_size=4, epochs=1, max_steps=60, log_every=5, image_every=30,
                                checkpoint_every=30))
