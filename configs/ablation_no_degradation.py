"""Tab. "Ablations" row 3: the full model (delightmono_r18) without `L_dg`."""
import dataclasses

from delightmono_jax import config


def get_config() -> config.Config:
  cfg = config.from_file("delightmono_r18")
  return dataclasses.replace(cfg, name="ablation_no_degradation",
                             loss=dataclasses.replace(cfg.loss, use_degradation=False))
