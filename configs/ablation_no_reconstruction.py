"""Tab. "Ablations" row 4: the full DeLightMono model without `reconstruction`."""
import dataclasses

from delightmono_jax import config


def get_config() -> config.Config:
  cfg = config.Config(name="ablation_no_reconstruction")
  return dataclasses.replace(cfg, loss=dataclasses.replace(cfg.loss, use_reconstruction=False))
