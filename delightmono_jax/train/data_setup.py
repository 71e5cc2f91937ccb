"""Datasets for training: the config's dataset, or the built-in synthetic one rendered once into a cache."""
import os
import pathlib
import sys

from delightmono_jax.data import build_dataset
from delightmono_jax.data import enhance
from delightmono_jax.errors import UserError


def cache_dir() -> pathlib.Path:
  root = os.environ.get("DELIGHTMONO_CACHE") or os.path.join(os.environ.get("XDG_CACHE_HOME", "~/.cache"),
                                                             "delightmono")
  return pathlib.Path(root).expanduser()


def _split_margin(cfg) -> int:
  """The frames a split lists must have every neighbour the frame offsets ask for."""
  return max(abs(int(o)) for o in cfg.data.frame_offsets)


def _synthetic_cache(cfg) -> pathlib.Path:
  margin = _split_margin(cfg)
  return cache_dir() / "synthetic" / (f"{cfg.data.synthetic_preset}-{cfg.data.height}x{cfg.data.width}-seed0"
                                      + (f"-margin{margin}" if margin != 1 else ""))


def data_location(cfg, data_arg: str | None = None) -> pathlib.Path:
  """The dataset's absolute path: ``--data`` if given, else ``data.path``; with neither, the synthetic preset's
  folder in the cache."""
  path = data_arg or cfg.data.path
  if path:
    return pathlib.Path(path).expanduser().absolute()
  if cfg.data.dataset != "synthetic":
    raise UserError(f"data.dataset={cfg.data.dataset!r} needs --data (or data.path): only the synthetic dataset "
                    "can be made here")
  return _synthetic_cache(cfg)


def resolve_data_path(cfg, data_arg: str | None = None) -> str:
  """``data_location``; the synthetic cache (also when a recorded config names it) is rendered there once, at the
  config's resolution (rendering at the training size is both faster and sharper than resizing), and rendered
  again if a render was cut short."""
  out = data_location(cfg, data_arg)
  if cfg.data.dataset != "synthetic" or out != _synthetic_cache(cfg):
    return str(out)
  from delightmono_jax.data.synthetic import render_dataset
  request = {"preset": cfg.data.synthetic_preset, "seed": 0, "progress": True, "reuse": True,
             "height": cfg.data.height, "width": cfg.data.width, "split_margin": _split_margin(cfg)}
  if not (out / "manifest.json").is_file():
    print(f"rendering the synthetic {cfg.data.synthetic_preset} dataset at {cfg.data.height}x{cfg.data.width} "
          f"into {out}", file=sys.stderr, flush=True)
  try:
    return str(render_dataset(out, **request))
  except FileExistsError:  # a render killed halfway, or one of an older renderer: the cache is ours to redo
    print(f"{out} holds an incomplete or outdated render: rendering it again", file=sys.stderr, flush=True)
    return str(render_dataset(out, overwrite=True, **request))


def split_exists(path: str, split: str) -> bool:
  return (pathlib.Path(path) / "splits" / f"{split}_files.txt").is_file()


def make_dataset(cfg, path: str, split: str, augment: bool):
  """The config's dataset of ``split``, its frames enhanced as ``data.enhance`` says."""
  dataset = build_dataset(cfg.data.dataset, path, split, cfg.data.height, cfg.data.width,
                          frame_offsets=tuple(cfg.data.frame_offsets), augment=augment,
                          **({"poses": True} if cfg.train.pose_source == "ground_truth" else {}))
  return dataset.enhance_with(enhance.from_config(cfg.data))
