"""Tab. "Ablations" row 5: the full DeLightMono model without `ratio`."""
import dataclasses

from delightmono_jax import config


def get_config() -> config.Config:
  cfg = config.Config(name="ablation_no_ratio")
  return dataclasses.replace(cfg, loss=dataclasses.replace(cfg.loss, use_ratio=False))
