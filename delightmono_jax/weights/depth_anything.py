"""Depth Anything (v1) weights <-> the ViT depth net's and ``DepthAnything``'s Flax params.

Three namings of the same tensors are read (which one is detected from the keys):

- ``original``: the Depth Anything release (``depth_anything_vitb14.pth``): ``pretrained.*`` (DINOv2, one fused
  ``attn.qkv``) and ``depth_head.*``;
- ``hf``: ``transformers``' ``DepthAnythingForDepthEstimation`` state dict: ``backbone.*`` with
  ``attention.{q,k,v,o}_proj``, ``neck.*``, ``head.*``;
- ``hf_hub``: the same model as its files on the Hugging Face hub name it (``attention.attention.{query,key,value}``,
  ``attention.output.dense``; ``transformers`` renames them when it loads).

DINOv2's ``mask_token`` (used only in its pretraining) and the coarsest fusion block's first residual unit (which
both torch codes build and never call: that block has no skip input) are not parameters here; they are skipped on
import and written as zeros on export, so that torch loads the result strictly. Parameters a file cannot hold
(low-rank adapters, EndoDAC's disparity heads) keep the values they are given.
"""
from typing import Iterator, Mapping

import numpy as np

from delightmono_jax.weights.convert import TO_FLAX, TO_TORCH, listed, set_path

DIALECTS = ("original", "hf", "hf_hub")
_MASK_TOKENS = {"original": "pretrained.mask_token", "hf": "backbone.embeddings.mask_token",
                "hf_hub": "backbone.embeddings.mask_token"}
_UNUSED_UNIT = {"original": "depth_head.scratch.refinenet4.resConfUnit1.conv{}",
                "hf": "neck.fusion_stage.layers.0.residual_layer1.convolution{}",
                "hf_hub": "neck.fusion_stage.layers.0.residual_layer1.convolution{}"}
_HF_ATTENTION = {"hf": {"query": "attention.q_proj", "key": "attention.k_proj", "value": "attention.v_proj",
                        "proj": "attention.o_proj"},
                 "hf_hub": {"query": "attention.attention.query", "key": "attention.attention.key",
                            "value": "attention.attention.value", "proj": "attention.output.dense"}}
_HF_HEAD = {"output_conv1": "head.conv1", "output_conv2_0": "head.conv2", "output_conv2_2": "head.conv3"}
_HF_EMBEDDINGS = {"cls_token": "cls_token", "pos_embed": "position_embeddings"}
_QKV = ("query", "key", "value")


def detect_dialect(state_dict: Mapping) -> str:
  keys = set(state_dict)
  if any(k.startswith("pretrained.") for k in keys):
    return "original"
  if any(".attention.attention.query." in k for k in keys):
    return "hf_hub"
  if any(k.startswith("backbone.embeddings.") for k in keys):
    return "hf"
  raise ValueError(f"not a Depth Anything state dict: no 'pretrained.*' or 'backbone.embeddings.*' keys among "
                   f"{len(keys)} ({listed(keys)})")


def _encoder_key(path: tuple, dialect: str) -> tuple[str, int | None]:
  """Flax path below ``encoder`` (module names, then the leaf) -> (torch key, slice of a fused qkv or None)."""
  original = dialect == "original"
  root = "pretrained" if original else "backbone.embeddings"
  if path[0] in ("cls_token", "pos_embed"):
    return f"{root}.{path[0] if original else _HF_EMBEDDINGS[path[0]]}", None
  leaf = {"kernel": "weight", "scale": "weight", "bias": "bias"}.get(path[-1])
  if path[0] == "patch_embed":
    return f"{root}.{'patch_embed.proj' if original else 'patch_embeddings.projection'}.{leaf}", None
  if path[0] == "norm":
    return f"{'pretrained.norm' if original else 'backbone.layernorm'}.{leaf}", None
  block = path[0].removeprefix("blocks_")
  module = path[1]
  prefix = f"pretrained.blocks.{block}" if original else f"backbone.encoder.layer.{block}"
  if module in ("ls1", "ls2"):
    return f"{prefix}.{module}.gamma" if original else f"{prefix}.layer_scale{module[-1]}.lambda1", None
  if module in ("norm1", "norm2"):
    return f"{prefix}.{module}.{leaf}", None
  if module in ("fc1", "fc2"):
    return f"{prefix}.mlp.{module}.{leaf}", None
  if original:
    return (f"{prefix}.attn.qkv.{leaf}", _QKV.index(module)) if module in _QKV else (f"{prefix}.attn.proj.{leaf}", None)
  return f"{prefix}.{_HF_ATTENTION[dialect][module]}.{leaf}", None


def _decoder_key(part: str, path: tuple, dialect: str) -> str:
  """Flax path below ``neck`` or ``head`` -> torch key."""
  leaf = {"kernel": "weight", "bias": "bias"}[path[-1]]
  module = path[0]
  if dialect == "original":
    if part == "head":
      return f"depth_head.scratch.{module.replace('output_conv2_', 'output_conv2.')}.{leaf}"
    if module.startswith(("projects_", "resize_layers_")):
      name, index = module.rsplit("_", 1)
      return f"depth_head.{name}.{index}.{leaf}"
    return f"depth_head.scratch.{'.'.join(path[:-1])}.{leaf}"
  if part == "head":
    return f"{_HF_HEAD[module]}.{leaf}"
  if module.startswith("projects_"):
    return f"neck.reassemble_stage.layers.{module.rsplit('_', 1)[1]}.projection.{leaf}"
  if module.startswith("resize_layers_"):
    return f"neck.reassemble_stage.layers.{module.rsplit('_', 1)[1]}.resize.{leaf}"
  if module.endswith("_rn"):
    return f"neck.convs.{int(module[len('layer')]) - 1}.{leaf}"
  layer = 4 - int(module.removeprefix("refinenet"))
  if path[1] == "out_conv":
    return f"neck.fusion_stage.layers.{layer}.projection.{leaf}"
  unit, conv = path[1].removeprefix("resConfUnit"), path[2].removeprefix("conv")
  return f"neck.fusion_stage.layers.{layer}.residual_layer{unit}.convolution{conv}.{leaf}"


def _leaves(tree, path=()) -> Iterator[tuple[tuple, np.ndarray]]:
  for name, child in tree.items():
    if isinstance(child, Mapping):
      yield from _leaves(child, path + (name,))
    else:
      yield path + (name,), child


def _rows(params: Mapping, dialect: str):
  """-> ``[(Flax leaf path, torch key, qkv slice or None)]`` for every leaf a Depth Anything file holds."""
  rows = []
  for path, _ in _leaves(params):
    part, rest = path[0], path[1:]
    if part == "encoder" and rest[-1] not in ("lora_a", "lora_b"):
      key, qkv = _encoder_key(tuple(n for n in rest if n != "dense"), dialect)
      rows.append((path, key, qkv))
    elif part in ("neck", "head"):
      rows.append((path, _decoder_key(part, rest, dialect), None))
  return rows


def _to_torch_layout(value: np.ndarray) -> np.ndarray:
  """Flax kernels -> torch (``convert.TO_TORCH``): conv HWIO -> OIHW (and PatchUpsample's [k, k, out, in] ->
  [in, out, k, k]), dense [in, out] -> [out, in]."""
  return value.transpose(TO_TORCH[value.ndim])


def _is_kernel(path: tuple) -> bool:
  return path[-1] == "kernel"


def from_depth_anything(state_dict: Mapping[str, np.ndarray], params: Mapping, what: str = "Depth Anything weights",
                        ignore_head: bool = False) -> dict:
  """Depth Anything's tensors -> a copy of ``params`` (a ``ViTDepthNet`` or ``DepthAnything`` params tree) with
  every leaf the file holds replaced. ``ignore_head``: the file's relative-depth head is not an error (the ViT depth
  net has EndoDAC's heads instead). Raises ValueError naming ``what``, the missing and unexpected keys and every
  shape mismatch (in torch layout)."""
  dialect = detect_dialect(state_dict)
  rows = _rows(params, dialect)
  flat = dict(_leaves(params))
  used = {key for _, key, _ in rows}
  head_prefixes = ("depth_head.scratch.output_conv", "head.")
  unexpected = {k for k in state_dict if k not in used and k not in _unused_keys(dialect)
                and not (ignore_head and k.startswith(head_prefixes))}
  missing = used - set(state_dict)
  mismatched = []
  for path, key, qkv in rows:
    if key not in state_dict:
      continue
    shape = tuple(np.shape(flat[path]))
    want = tuple(shape[i] for i in TO_TORCH[len(shape)]) if _is_kernel(path) else shape
    got = tuple(np.shape(state_dict[key]))
    if qkv is not None:   # fused q, k, v: three equal thirds of the first axis
      got = (got[0] // 3,) + got[1:] if got and got[0] % 3 == 0 else None
    if got != tuple(want):
      mismatched.append(f"{key} got {tuple(np.shape(state_dict[key]))} expected {tuple(want)}"
                        + (" (a third of it)" if qkv is not None else ""))
  problems = [f"{label}: {listed(keys)}" for label, keys in (("missing keys", missing), ("unexpected keys", unexpected))
              if keys]
  if mismatched:
    problems.append(f"shape mismatch: {'; '.join(mismatched)}")
  if problems:
    raise ValueError(f"{what} ({dialect} naming, {len(state_dict)} keys): the state dict does not fit the model. "
                     + " | ".join(problems))
  out = {path: np.asarray(value) for path, value in flat.items()}
  for path, key, qkv in rows:
    value = np.asarray(state_dict[key], np.float32)
    if qkv is not None:
      value = np.split(value, 3, axis=0)[qkv]
    out[path] = np.ascontiguousarray(value.transpose(TO_FLAX[value.ndim])) if _is_kernel(path) else value
  tree = {}
  for path, value in out.items():
    set_path(tree, path, value)
  return tree


def to_depth_anything(params: Mapping, dialect: str = "hf") -> dict[str, np.ndarray]:
  """The inverse of ``from_depth_anything``: a Depth Anything state dict in ``dialect``'s names and torch layout
  (float32; the original naming's query, key and value fused into one qkv; the mask token and the unused residual
  unit as zeros)."""
  if dialect not in DIALECTS:
    raise ValueError(f"dialect {dialect!r}: expected one of {DIALECTS}")
  flat = dict(_leaves(params))
  state_dict, fused = {}, {}
  for path, key, qkv in _rows(params, dialect):
    value = np.asarray(flat[path], np.float32)
    value = _to_torch_layout(value) if _is_kernel(path) else value
    if qkv is None:
      state_dict[key] = np.ascontiguousarray(value)
    else:
      fused.setdefault(key, [None] * 3)[qkv] = value
  state_dict.update({key: np.concatenate(parts, axis=0) for key, parts in fused.items()})
  if "neck" in params:
    unit = params["neck"]["refinenet4"]["resConfUnit2"]
    features = np.shape(unit["conv1"]["bias"])[0]
    for conv in ("1", "2"):
      state_dict[f"{_UNUSED_UNIT[dialect].format(conv)}.weight"] = np.zeros((features, features, 3, 3), np.float32)
      state_dict[f"{_UNUSED_UNIT[dialect].format(conv)}.bias"] = np.zeros((features,), np.float32)
  state_dict[_MASK_TOKENS[dialect]] = np.zeros((1, np.shape(params["encoder"]["cls_token"])[-1]), np.float32)
  return state_dict


def _unused_keys(dialect: str) -> set[str]:
  return {_MASK_TOKENS[dialect]} | {f"{_UNUSED_UNIT[dialect].format(c)}.{leaf}" for c in "12" for leaf in ("weight",
                                                                                                         "bias")}
