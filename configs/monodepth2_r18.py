"""The baseline: Monodepth2 ResNet-18, the full model (delightmono_r18) with only `L_pe^I` and smoothness
(Tab. "Ablations" row 1)."""
import dataclasses

from delightmono_jax import config


def get_config() -> config.Config:
  cfg = config.from_file("delightmono_r18")
  return dataclasses.replace(cfg, name="monodepth2_r18", loss=dataclasses.replace(
      cfg.loss, use_pe_reflectance=False, use_degradation=False, use_reconstruction=False, use_ratio=False))
