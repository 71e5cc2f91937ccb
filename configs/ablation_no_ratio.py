"""Tab. "Ablations" row 5: the full model (delightmono_r18) without `L_ratio`."""
import dataclasses

from delightmono_jax import config


def get_config() -> config.Config:
  cfg = config.from_file("delightmono_r18")
  return dataclasses.replace(cfg, name="ablation_no_ratio", loss=dataclasses.replace(cfg.loss, use_ratio=False))
