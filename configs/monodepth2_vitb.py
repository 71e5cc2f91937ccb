"""The ViT-B baseline, the paper's "DA (finetune)" row: Depth Anything ViT-B (delightmono_vitb's depth net, its
adapters and settings) fine-tuned with the Monodepth2 losses only (`L_pe^I` and smoothness), as monodepth2_r18 is to
delightmono_r18.

From delightmono_vitb, whose docstring gives the sources (EndoDAC's options.py and models/endodac): 256x320 frames
resized to 224x280 for the ViT, rank-4 adapters on the MLPs with the rest of the encoder frozen, Adam at learning
rate 1e-4, disparity smoothness 1e-3, depth 0.1-150 on SCARED's protocol.
"""
import dataclasses

from delightmono_jax import config


def get_config() -> config.Config:
  cfg = config.from_file("delightmono_vitb")
  return dataclasses.replace(cfg, name="monodepth2_vitb", loss=dataclasses.replace(
      cfg.loss, use_pe_reflectance=False, use_degradation=False, use_reconstruction=False, use_ratio=False))
