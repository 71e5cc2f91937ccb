"""Tab. "Ablations" row 2: the full DeLightMono model without `pe_reflectance`."""
import dataclasses

from delightmono_jax import config


def get_config() -> config.Config:
  cfg = config.Config(name="ablation_no_pe_reflectance")
  return dataclasses.replace(cfg, loss=dataclasses.replace(cfg.loss, use_pe_reflectance=False))
