"""DeLightMono with the Monodepth2 ResNet-18 base (the paper's full model, Tab. "Ablations" row 6).

Paper implementation: Adam (0.9, 0.99), lr 1e-4 x0.3 every 10 epochs, 30 epochs, batch 12, 320x256, flip and
colour jitter; all four DeLightMono terms with weight 1; beta 0.2 (docs/losses.md).
"""
from delightmono_jax import config


def get_config() -> config.Config:
  return config.Config(name="delightmono_r18")
