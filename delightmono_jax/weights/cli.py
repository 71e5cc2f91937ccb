"""`delightmono import-weights`: torchvision / Monodepth2 / Depth Anything weights -> an orbax checkpoint training
starts from.

Writes the groups it can fill: 'depth' and 'pose' (from Monodepth2 files if ``--monodepth2-dir`` is given,
else their encoders from the ImageNet ResNet, the pose conv1 repeated and halved) and 'illumination' (its
encoder from the ImageNet ResNet). ``--depth-anything FILE`` fills the ViT depth net of ``--config`` (a config with
``model.depth_backbone=vit``) from a Depth Anything file instead: its DINOv2 encoder and DPT decoder; its
relative-depth head is not used. Parts not imported (decoders, the illumination head, EndoDAC's disparity heads, the
low-rank adapters) are initialised from ``--seed``, so that every written group is complete.
"""
import argparse
import dataclasses

import jax

import numpy as np

from delightmono_jax import config
from delightmono_jax.models import build_networks, init_variables
from delightmono_jax.weights.checkpoint import check_new_directory, save_variables
from delightmono_jax.weights.depth_anything import from_depth_anything
from delightmono_jax.weights.files import find_weights_file, load_state_dict
from delightmono_jax.weights.monodepth2 import (depth_net_from_monodepth2, encoder_state_dict,
                                                pose_net_from_monodepth2)
from delightmono_jax.weights.torchvision import infer_num_layers, resnet_from_torchvision

_INIT_SIZE = 64


def add_arguments(parser: argparse.ArgumentParser) -> None:
  parser.add_argument("--encoder", help="ImageNet torchvision ResNet-18/34/50 state dict (.pth/.pt/.safetensors/.npz)")
  parser.add_argument("--monodepth2-dir", help="folder with Monodepth2's encoder, depth, pose_encoder, pose files")
  parser.add_argument("--depth-anything", help="Depth Anything state dict (the original release's or transformers' "
                      "naming; .pth/.pt/.safetensors/.npz) for the ViT depth net of --config")
  parser.add_argument("--config", default="delightmono_vitb",
                      help="with --depth-anything: the config whose depth net is filled (default delightmono_vitb)")
  parser.add_argument("overrides", nargs="*", metavar="key=value", help="overrides of --config, e.g. model.vit.dim=384")
  parser.add_argument("--out", required=True, help="new checkpoint directory")
  parser.add_argument("--seed", type=int, default=0, help="initialises the parts that are not imported")


def _encoder_only(encoder: dict) -> dict:
  return {"params": {"encoder": encoder["params"]}, "batch_stats": {"encoder": encoder["batch_stats"]}}


def _overlay(base: dict, update: dict) -> dict:
  merged = dict(base)
  for key, value in update.items():
    merged[key] = _overlay(base[key], value) if isinstance(value, dict) else value
  return merged


def import_weights(encoder_path=None, monodepth2_dir=None, seed: int = 0) -> dict:
  """-> ``{group: variables}`` for 'depth', 'pose' and (with an ImageNet encoder) 'illumination'."""
  if encoder_path is None and monodepth2_dir is None:
    raise ValueError("import-weights: got neither --encoder nor --monodepth2-dir; give at least one")
  imported, layers = {}, {}
  if monodepth2_dir is not None:
    files = {stem: load_state_dict(find_weights_file(monodepth2_dir, stem))
             for stem in ("encoder", "depth", "pose_encoder", "pose")}
    imported["depth"] = depth_net_from_monodepth2(files["encoder"], files["depth"])
    imported["pose"] = pose_net_from_monodepth2(files["pose_encoder"], files["pose"])
    layers["depth"] = infer_num_layers(encoder_state_dict(files["encoder"]))
    layers["pose"] = infer_num_layers(encoder_state_dict(files["pose_encoder"]))
  if encoder_path is not None:
    imagenet = load_state_dict(encoder_path)
    num_layers = infer_num_layers(imagenet)
    for group, num_input_images in (("depth", 1), ("pose", 2), ("illumination", 1)):
      if group not in imported:
        imported[group] = _encoder_only(resnet_from_torchvision(imagenet, num_layers, num_input_images))
        layers[group] = num_layers
  model_cfg = dataclasses.replace(config.ModelConfig(), **{f"{g}_layers": n for g, n in layers.items()})
  initial = init_variables(build_networks(model_cfg), jax.random.key(seed), _INIT_SIZE, _INIT_SIZE)
  return {group: _overlay(initial[group], variables) for group, variables in imported.items()}


def import_depth_anything(path, cfg: config.Config, seed: int = 0) -> dict:
  """-> ``{'depth': variables}``: ``cfg``'s ViT depth net with the file's encoder and decoder."""
  if cfg.model.depth_backbone != "vit":
    raise ValueError(f"import-weights --depth-anything: config {cfg.name!r} has model.depth_backbone="
                     f"{cfg.model.depth_backbone!r}; it needs 'vit' (e.g. --config delightmono_vitb)")
  depth_net = build_networks(cfg.model).depth
  images = np.zeros((1, _INIT_SIZE, _INIT_SIZE, 3), np.float32)
  initial = jax.jit(depth_net.init, static_argnames="train")(jax.random.key(seed), images, train=False)
  params = from_depth_anything(load_state_dict(path), jax.tree.map(np.asarray, initial["params"]),
                               what=f"Depth Anything file {str(path)!r} for config {cfg.name!r} (model.vit)",
                               ignore_head=True)
  return {"depth": {"params": params}}


def run(args) -> int:
  check_new_directory(args.out)
  if args.depth_anything:
    if args.encoder or args.monodepth2_dir:
      raise ValueError("import-weights: --depth-anything fills the ViT depth net on its own; give it without "
                       "--encoder and --monodepth2-dir")
    groups = import_depth_anything(args.depth_anything, config.load_config(args.config, args.overrides), args.seed)
  elif args.overrides:
    raise ValueError(f"import-weights: config overrides {args.overrides} are only read with --depth-anything")
  else:
    groups = import_weights(args.encoder, args.monodepth2_dir, args.seed)
  save_variables(args.out, groups)
  print(f"wrote {args.out}: groups {', '.join(sorted(groups))}")
  return 0
