"""Tab. "Ablations" row 2: the full model (delightmono_r18) without `L_pe^R`."""
import dataclasses

from delightmono_jax import config


def get_config() -> config.Config:
  cfg = config.from_file("delightmono_r18")
  return dataclasses.replace(cfg, name="ablation_no_pe_reflectance",
                             loss=dataclasses.replace(cfg.loss, use_pe_reflectance=False))
