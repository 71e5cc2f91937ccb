"""The paper's Table 1 row "LIME": the Monodepth2 baseline on frames enhanced by LIME (Guo et al., TIP 2017; the
sped-up solver with the structure-aware weights of its Strategy III) in training and inference. alpha 0.15,
gamma 0.8, sigma 2: the paper does not give LIME's parameters; these are our choice, stated here."""
import dataclasses

from delightmono_jax import config


def get_config() -> config.Config:
  cfg = config.from_file("monodepth2_r18")
  return dataclasses.replace(cfg, name="enhance_lime", data=dataclasses.replace(
      cfg.data, enhance="lime", lime_alpha=0.15, lime_gamma=0.8, lime_sigma=2.0))
