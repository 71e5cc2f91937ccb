"""The paper's Table 1 row "CLAHE": the Monodepth2 baseline on frames enhanced by CLAHE (OpenCV, on Lab's L) in
training and inference. Clip limit 2 and an 8x8 tile grid: the paper does not give CLAHE's parameters."""
import dataclasses

from delightmono_jax import config


def get_config() -> config.Config:
  cfg = config.from_file("monodepth2_r18")
  return dataclasses.replace(cfg, name="enhance_clahe", data=dataclasses.replace(
      cfg.data, enhance="clahe", clahe_clip_limit=2.0, clahe_tiles=8))
