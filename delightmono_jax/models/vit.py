"""DINOv2's vision transformer (the Depth Anything encoder), with optional low-rank adapters.

Patch embedding (a ``patch_size`` conv), a class token, learned position embeddings for a square ``pretrain_grid``
of patches interpolated bicubically to the input's grid as DINOv2 does, and pre-norm blocks with layer scale.
Parameter names follow the original DINOv2 modules (``weights/depth_anything.py`` maps them to both checkpoint
namings); sizes are fields, so ViT-S/B/L are configs (``VIT_SIZES``).
"""
from typing import Any

import flax.linen as nn
import jax
import jax.numpy as jnp

from delightmono_jax.models.layers import rematerialised
from delightmono_jax.ops.resize import resize_bicubic

# (dim, blocks, heads) of the DINOv2 encoders Depth Anything ships; every one has 64-dim heads and MLP ratio 4
VIT_SIZES = {"vits": (384, 12, 6), "vitb": (768, 12, 12), "vitl": (1024, 24, 16)}
LORA_TARGETS = ("query", "key", "value", "proj", "fc1", "fc2")
_TRUNC_NORMAL = nn.initializers.truncated_normal(0.02)
_LAYER_NORM_EPSILON = 1e-6


class LoRADense(nn.Module):
  """``nn.Dense`` (params ``kernel``, ``bias``) plus, for ``rank`` > 0, a low-rank update ``x A B * alpha / rank``
  (params ``lora_a`` [in, rank], ``lora_b`` [rank, out]; B starts at zero, so the layer starts as the plain one).
  loralib's initialisation: A is torch's default Linear init (kaiming uniform, a = sqrt(5))."""
  features: int
  rank: int = 0
  alpha: float = 1.0
  dtype: Any = jnp.float32

  @nn.compact
  def __call__(self, x):
    y = nn.Dense(self.features, dtype=self.dtype, param_dtype=jnp.float32, kernel_init=_TRUNC_NORMAL,
                 name="dense")(x)
    if self.rank == 0:
      return y
    a = self.param("lora_a", nn.initializers.variance_scaling(1.0 / 3.0, "fan_in", "uniform"),
                   (x.shape[-1], self.rank), jnp.float32)
    b = self.param("lora_b", nn.initializers.zeros, (self.rank, self.features), jnp.float32)
    update = (x @ a.astype(self.dtype)) @ b.astype(self.dtype)
    return y + update * jnp.asarray(self.alpha / self.rank, self.dtype)


class Block(nn.Module):
  """Pre-norm transformer block: ``x + ls1 * attn(norm1(x))``, then ``x + ls2 * mlp(norm2(x))`` (exact GELU)."""
  heads: int
  mlp_ratio: float = 4.0
  lora_rank: int = 0
  lora_alpha: float = 1.0
  lora_targets: tuple[str, ...] = ()
  dtype: Any = jnp.float32

  def _dense(self, features, name):
    rank = self.lora_rank if name in self.lora_targets else 0
    return LoRADense(features, rank, self.lora_alpha, self.dtype, name=name)

  @nn.compact
  def __call__(self, x):
    batch, tokens, dim = x.shape
    head_dim = dim // self.heads
    norm = lambda name: nn.LayerNorm(_LAYER_NORM_EPSILON, dtype=self.dtype, param_dtype=jnp.float32, name=name)
    scale = lambda name: self.param(name, nn.initializers.constant(1e-5), (dim,), jnp.float32).astype(self.dtype)
    y = norm("norm1")(x)
    q, k, v = (self._dense(dim, name)(y).reshape(batch, tokens, self.heads, head_dim)
               for name in ("query", "key", "value"))
    attended = jax.nn.dot_product_attention(q, k, v).reshape(batch, tokens, dim)
    x = x + self._dense(dim, "proj")(attended) * scale("ls1")
    y = nn.gelu(self._dense(int(dim * self.mlp_ratio), "fc1")(norm("norm2")(x)), approximate=False)
    return x + self._dense(dim, "fc2")(y) * scale("ls2")


class VisionTransformer(nn.Module):
  """``__call__(images [B, H, W, C])`` with H, W multiples of ``patch_size`` -> the outputs of ``feature_blocks``
  (0-based block indices, in their order), each after the final LayerNorm, class token dropped:
  ``[B, H/p, W/p, dim]`` in ``dtype``. Blocks after the last feature block are not built.

  ``interpolate_offset``: DINOv2's position-embedding interpolation resizes the ``pretrain_grid`` square to the
  input's grid by the scale factor ``(n + offset) / pretrain_grid`` (offset 0.1, the original code), or by size
  (offset 0, as ``transformers`` does); at the pretraining grid both give the embeddings unchanged.
  ``remat``: each block under ``layers.rematerialised``.
  """
  patch_size: int = 14
  dim: int = 768
  depth: int = 12
  heads: int = 12
  mlp_ratio: float = 4.0
  pretrain_grid: int = 37
  feature_blocks: tuple[int, ...] = (2, 5, 8, 11)
  interpolate_offset: float = 0.1
  lora_rank: int = 0
  lora_alpha: float = 1.0
  lora_targets: tuple[str, ...] = ("fc1", "fc2")
  dtype: Any = jnp.float32
  remat: str = "none"

  def position_embedding(self, pos_embed, rows: int, columns: int):
    """``[1, 1 + g*g, dim]`` -> ``[1, 1 + rows*columns, dim]`` (float32, as both reference codes interpolate)."""
    g = self.pretrain_grid
    if (rows, columns) == (g, g):
      return pos_embed
    grid = pos_embed[:, 1:].reshape(1, g, g, -1)
    scale = ((rows + self.interpolate_offset) / g, (columns + self.interpolate_offset) / g) \
        if self.interpolate_offset else None
    patches = resize_bicubic(grid, rows, columns, scale).reshape(1, rows * columns, -1)
    return jnp.concatenate([pos_embed[:, :1], patches], axis=1)

  @nn.compact
  def __call__(self, images):
    batch, height, width, _ = images.shape
    p = self.patch_size
    if height % p or width % p:
      raise ValueError(f"VisionTransformer images: got {height}x{width}; height and width must be multiples of the "
                       f"patch size {p}")
    bad = [b for b in self.feature_blocks if not 0 <= b < self.depth]
    if bad or self.dim % self.heads:
      raise ValueError(f"VisionTransformer: feature blocks {self.feature_blocks} must lie in 0..{self.depth - 1} and "
                       f"heads {self.heads} must divide dim {self.dim}")
    rows, columns = height // p, width // p
    x = nn.Conv(self.dim, (p, p), (p, p), padding="VALID", dtype=self.dtype, param_dtype=jnp.float32,
                name="patch_embed")(images.astype(self.dtype)).reshape(batch, rows * columns, self.dim)
    cls_token = self.param("cls_token", nn.initializers.normal(1e-6), (1, 1, self.dim), jnp.float32)
    pos_embed = self.param("pos_embed", _TRUNC_NORMAL, (1, 1 + self.pretrain_grid ** 2, self.dim), jnp.float32)
    x = jnp.concatenate([jnp.broadcast_to(cls_token, (batch, 1, self.dim)).astype(self.dtype), x], axis=1)
    x = x + self.position_embedding(pos_embed, rows, columns).astype(self.dtype)
    norm = nn.LayerNorm(_LAYER_NORM_EPSILON, dtype=self.dtype, param_dtype=jnp.float32, name="norm")
    block = rematerialised(Block, self.remat)
    outputs = {}
    for i in range(max(self.feature_blocks) + 1):
      x = block(self.heads, self.mlp_ratio, self.lora_rank, self.lora_alpha, tuple(self.lora_targets), self.dtype,
                name=f"blocks_{i}")(x)
      if i in self.feature_blocks:
        outputs[i] = norm(x)[:, 1:].reshape(batch, rows, columns, self.dim)
    return [outputs[i] for i in self.feature_blocks]
