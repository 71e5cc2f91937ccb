"""Datasets for training: the config's dataset, or the built-in synthetic one rendered once into a cache."""
import os
import pathlib

from delightmono_jax.data import build_dataset


def cache_dir() -> pathlib.Path:
  root = os.environ.get("DELIGHTMONO_CACHE") or os.path.join(os.environ.get("XDG_CACHE_HOME", "~/.cache"),
                                                             "delightmono")
  return pathlib.Path(root).expanduser()


def resolve_data_path(cfg, data_arg: str | None = None) -> str:
  """``--data`` if given, else ``data.path``; with neither, the synthetic preset rendered into the cache once, at
  the config's resolution (rendering at the training size is both faster and sharper than resizing)."""
  path = data_arg or cfg.data.path
  if path:
    return path
  if cfg.data.dataset != "synthetic":
    raise ValueError(f"data.dataset={cfg.data.dataset!r} needs --data (or data.path): only the synthetic dataset "
                     "can be made here")
  from delightmono_jax.data.synthetic import render_dataset
  size = {"height": cfg.data.height, "width": cfg.data.width}
  out = cache_dir() / "synthetic" / f"{cfg.data.synthetic_preset}-{size['height']}x{size['width']}-seed0"
  return str(render_dataset(out, preset=cfg.data.synthetic_preset, seed=0, progress=True, reuse=True, **size))


def split_exists(path: str, split: str) -> bool:
  return (pathlib.Path(path) / "splits" / f"{split}_files.txt").is_file()


def make_dataset(cfg, path: str, split: str, augment: bool):
  return build_dataset(cfg.data.dataset, path, split, cfg.data.height, cfg.data.width,
                       frame_offsets=tuple(cfg.data.frame_offsets), augment=augment)
