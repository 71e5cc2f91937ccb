"""The paper's Table 1 row "SCI": the Monodepth2 baseline on frames enhanced by SCI (Ma et al., CVPR 2022) in
training and inference, its illumination network trained first on the training split's frames and then frozen:

  delightmono train-enhancer --method sci --data DIR --out sci.npz
  delightmono train --config enhance_sci --data DIR data.sci_weights=$PWD/sci.npz
"""
import dataclasses

from delightmono_jax import config


def get_config() -> config.Config:
  cfg = config.from_file("monodepth2_r18")
  return dataclasses.replace(cfg, name="enhance_sci", data=dataclasses.replace(cfg.data, enhance="sci"))
