"""Tab. "Ablations" row 3: the full DeLightMono model without `degradation`."""
import dataclasses

from delightmono_jax import config


def get_config() -> config.Config:
  cfg = config.Config(name="ablation_no_degradation")
  return dataclasses.replace(cfg, loss=dataclasses.replace(cfg.loss, use_degradation=False))
