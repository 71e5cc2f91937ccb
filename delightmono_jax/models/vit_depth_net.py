"""The ViT depth net: Depth Anything's DINOv2 encoder and DPT decoder with EndoDAC's four sigmoid-disparity heads,
a drop-in for ``DepthNet`` (``model.depth_backbone = "vit"``); and Depth Anything itself, with its relative-depth head
(what imported weights compute before any fine-tuning)."""
from typing import Any

import flax.linen as nn
import jax.numpy as jnp

from delightmono_jax.models.depth_net import SIZE_MULTIPLE
from delightmono_jax.models.dpt import DisparityHead, DPTNeck, RelativeDepthHead
from delightmono_jax.models.vit import VisionTransformer
from delightmono_jax.ops.resize import resize_bilinear_align_corners

PATCH_GRID_STRIDE = 16   # the ViT sees a (H/16) x (W/16) patch grid: EndoDAC's 224x280 input for 256x320 frames


def vision_transformer(vit_cfg, dtype, remat: str = "none", name: str = "encoder") -> VisionTransformer:
  """``config.ViTConfig`` -> the encoder (with adapters of ``lora_rank`` when ``finetune`` is "lora")."""
  return VisionTransformer(
      vit_cfg.patch_size, vit_cfg.dim, vit_cfg.blocks, vit_cfg.heads, 4.0, vit_cfg.pretrain_grid,
      tuple(vit_cfg.feature_blocks), vit_cfg.interpolate_offset,
      vit_cfg.lora_rank if vit_cfg.finetune == "lora" else 0, vit_cfg.lora_alpha, tuple(vit_cfg.lora_targets), dtype,
      remat, name=name)


class ViTDepthNet(nn.Module):
  """``__call__(images [B,H,W,3] in [0,1], train)`` -> ``{s: sigmoid disparity [B,H/2^s,W/2^s,1] float32}``.

  As EndoDAC: the raw frame (no ImageNet normalisation) resized bilinearly with aligned corners to
  ``(14 H/16, 14 W/16)``, so the patch grid is ``(H/16, W/16)``; the DPT pyramid's four maps (at H/2 .. H/16) each
  feed a ``DisparityHead`` (x2), giving scales 0..3. H and W must be multiples of 32 (the reassembly halves the
  grid). ``train`` is unused (no BatchNorm, no dropout); it keeps DepthNet's signature.
  """
  vit: Any                            # config.ViTConfig
  scales: tuple[int, ...] = (0, 1, 2, 3)
  dtype: Any = jnp.float32
  remat: str = "none"

  @nn.compact
  def __call__(self, images, train: bool):
    del train
    height, width = images.shape[1:3]
    if height % SIZE_MULTIPLE or width % SIZE_MULTIPLE:
      raise ValueError(f"ViTDepthNet images: got height x width {height}x{width}; height and width must be "
                       f"multiples of {SIZE_MULTIPLE}")
    bad = [s for s in self.scales if s not in range(4)]
    if bad:
      raise ValueError(f"ViTDepthNet scales: got {self.scales}, expected values in 0..3")
    p = self.vit.patch_size
    pixels = resize_bilinear_align_corners(images.astype(jnp.float32), height // PATCH_GRID_STRIDE * p,
                                           width // PATCH_GRID_STRIDE * p)
    features = vision_transformer(self.vit, self.dtype, self.remat)(pixels)
    paths = DPTNeck(tuple(self.vit.dpt_channels), self.vit.dpt_features, self.dtype, name="neck")(features)
    return {s: DisparityHead(self.dtype, name=f"conv_depth_{s + 1}")(paths[s]) for s in self.scales}


class DepthAnything(nn.Module):
  """Depth Anything: ``__call__(pixel_values [B,H,W,3])``, normalised as its preprocessing does, H and W multiples
  of the patch size -> ``[B, H, W]`` relative inverse depth (float32)."""
  vit: Any                            # config.ViTConfig
  head_hidden: int = 32
  dtype: Any = jnp.float32

  @nn.compact
  def __call__(self, pixel_values):
    features = vision_transformer(self.vit, self.dtype)(pixel_values)
    paths = DPTNeck(tuple(self.vit.dpt_channels), self.vit.dpt_features, self.dtype, name="neck")(features)
    return RelativeDepthHead(self.head_hidden, self.dtype, name="head")(paths[0], pixel_values.shape[1:3])
