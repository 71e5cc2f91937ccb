"""Tab. "Ablations" row 4: the full model (delightmono_r18) without `L_rec`."""
import dataclasses

from delightmono_jax import config


def get_config() -> config.Config:
  cfg = config.from_file("delightmono_r18")
  return dataclasses.replace(cfg, name="ablation_no_reconstruction",
                             loss=dataclasses.replace(cfg.loss, use_reconstruction=False))
