"""A few steps on the tiny synthetic preset, for tests and CI (64x64, batch 2)."""
import dataclasses

from delightmono_jax import config


def get_config() -> config.Config:
  cfg = config.from_file("delightmono_r18")
  return dataclasses.replace(
      cfg, name="tiny",
      data=dataclasses.replace(cfg.data, synthetic_preset="tiny", height=64, width=64, augment=True),
      train=dataclasses.replace(cfg.train, batch_size=2, epochs=1, max_steps=4, log_every=1, image_every=0,
                                checkpoint_every=2, val_max_batches=1))
