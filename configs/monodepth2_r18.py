"""The baseline: Monodepth2 ResNet-18 (L_pe^I + smoothness only; Tab. "Ablations" row 1)."""
import dataclasses

from delightmono_jax import config


def get_config() -> config.Config:
  cfg = config.Config(name="monodepth2_r18")
  return dataclasses.replace(cfg, loss=dataclasses.replace(cfg.loss, use_pe_reflectance=False, use_degradation=False,
                                                           use_reconstruction=False, use_ratio=False))
