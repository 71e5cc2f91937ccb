"""DeLightMono with the Depth Anything ViT-B base (the paper's Tab. 2 and 3 ViT-B rows): delightmono_r18 with the
depth net replaced by DINOv2 ViT-B/14 + DPT and EndoDAC's four sigmoid-disparity heads (docs/networks.md, "ViT depth
net"); the pose, reflectance and illumination nets and every loss setting stay as in delightmono_r18.

Settings from EndoDAC (Cui et al. 2024, its options.py and models/endodac), which the paper follows for this base:
the frame resized to 224x280 (a 16x20 patch grid) from 256x320; features of blocks 2, 5, 8, 11; DPT with 128
features and reassembly to 96/192/384/768 channels; rank-4 adapters on each block's MLP fc1 and fc2 with the rest of
the encoder frozen; Adam, learning rate 1e-4, disparity smoothness 1e-3, depth 0.1-150 (SCARED's protocol).
EndoDAC trains 20 epochs of batch 8 with a step decay every 10; the paper states its own schedule (30 epochs, batch
12, x0.3 every 10) for all its models, kept here. Start from a Depth Anything file: `delightmono import-weights
--depth-anything depth_anything_vitb14.pth --config delightmono_vitb --out DIR`, then train.init_weights=DIR.
"""
import dataclasses

from delightmono_jax import config


def get_config() -> config.Config:
  cfg = config.from_file("delightmono_r18")
  vit = config.ViTConfig(dim=768, blocks=12, heads=12, patch_size=14, pretrain_grid=37, feature_blocks=(2, 5, 8, 11),
                         interpolate_offset=0.1, dpt_features=128, dpt_channels=(96, 192, 384, 768), finetune="lora",
                         lora_rank=4, lora_alpha=1.0, lora_targets=("fc1", "fc2"))
  return dataclasses.replace(cfg, name="delightmono_vitb",
                             model=dataclasses.replace(cfg.model, depth_backbone="vit", vit=vit),
                             optim=dataclasses.replace(cfg.optim, learning_rate=1e-4))
