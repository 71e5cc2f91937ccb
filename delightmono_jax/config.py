"""Experiment configuration as data.

A config file in ``configs/`` defines ``get_config() -> Config``. Every field can be overridden from the command
line with dotted ``key=value`` pairs (``loss.beta=0.3``, ``model.dtype=bfloat16``, ``data.height=128``), parsed as
Python literals where possible. The model section is fingerprinted so that a checkpoint is never resumed under a
different model.
"""
import ast
import dataclasses
import hashlib
import importlib.util
import json
import pathlib
from typing import Any


@dataclasses.dataclass(frozen=True)
class ModelConfig:
  depth_layers: int = 18              # ResNet depth of the depth encoder (18, 34, 50)
  pose_layers: int = 18
  illumination_layers: int = 18
  scales: tuple[int, ...] = (0, 1, 2, 3)
  pose_scale: float = 0.01            # Monodepth2; AF-SfMLearner uses 0.001
  min_depth: float = 0.1              # disparity range of the sigmoid head (DESIGN.md section 2)
  max_depth: float = 100.0
  reflectance_channels: int = 64      # RetinexNet's decomposition net width
  reflectance_layers: int = 5
  dtype: str = "float32"              # compute dtype; "bfloat16" keeps f32 params and BatchNorm statistics


@dataclasses.dataclass(frozen=True)
class LossConfig:
  """Weights and switches of every term (DESIGN.md section 3); a switched-off term is not computed."""
  use_pe_image: bool = True
  use_smoothness: bool = True
  use_pe_reflectance: bool = True
  use_degradation: bool = True
  use_reconstruction: bool = True
  use_ratio: bool = True
  w_pe_image: float = 1.0
  w_smoothness: float = 1e-3          # divided by 2**scale
  w_pe_reflectance: float = 1.0
  w_degradation: float = 1.0
  w_reconstruction: float = 1.0
  w_ratio: float = 1.0
  ssim_weight: float = 0.85
  automask: bool = True
  beta: float = 0.2                   # attenuation exp(-beta * D / mean(D))
  attenuation_sign: float = -1.0      # -1: farther is darker (physical); +1: the paper's Eq. (rec) as printed
  center_range: float = 1.0           # light centre = (sigmoid * range - (range - 1) / 2) in normalised units
  ratio_hi: float = 95.0
  ratio_lo: float = 20.0
  ratio_eps: float = 1e-3


@dataclasses.dataclass(frozen=True)
class OptimConfig:
  learning_rate: float = 1e-4
  b1: float = 0.9
  b2: float = 0.99
  decay_factor: float = 0.3
  decay_every_epochs: int = 10
  grad_clip_norm: float = 0.0         # 0 disables
  skip_nonfinite: bool = False        # True: skip a non-finite step and count it; False: stop the run


@dataclasses.dataclass(frozen=True)
class DataConfig:
  dataset: str = "synthetic"          # synthetic | scared | hamlyn | folder
  path: str = ""                      # empty: render the default synthetic dataset into the cache
  synthetic_preset: str = "laparoscopy"
  height: int = 256
  width: int = 320
  frame_offsets: tuple[int, ...] = (0, -1, 1)
  augment: bool = True
  num_workers: int = 0
  prefetch: int = 2
  protocol: str = "synthetic"         # evaluation protocol preset


@dataclasses.dataclass(frozen=True)
class TrainConfig:
  batch_size: int = 12
  epochs: int = 30
  max_steps: int = 0                  # 0: run all epochs; >0: stop after this many steps (tests, quickstart)
  seed: int = 0
  log_every: int = 50
  image_every: int = 500
  checkpoint_every: int = 0           # steps; 0: once per epoch
  keep_checkpoints: int = 3
  validate: bool = True
  val_max_batches: int = 0            # 0: the whole val split
  init_weights: str = ""              # an `import-weights` checkpoint to start from (ImageNet / Monodepth2)
  evaluate_test: bool = True          # evaluate the test split when training ends


@dataclasses.dataclass(frozen=True)
class Config:
  name: str = "delightmono_r18"
  model: ModelConfig = ModelConfig()
  loss: LossConfig = LossConfig()
  optim: OptimConfig = OptimConfig()
  data: DataConfig = DataConfig()
  train: TrainConfig = TrainConfig()


def load_config(path: str, overrides=()) -> Config:
  """Imports ``get_config()`` from a config file and applies ``key=value`` overrides."""
  file = pathlib.Path(path)
  if not file.is_file():
    raise FileNotFoundError(f"config file {path!r} does not exist")
  spec = importlib.util.spec_from_file_location(f"delightmono_config_{file.stem}", file)
  module = importlib.util.module_from_spec(spec)
  spec.loader.exec_module(module)
  if not hasattr(module, "get_config"):
    raise ValueError(f"config file {path!r} defines no get_config()")
  return apply_overrides(module.get_config(), overrides)


def _parse_value(text: str) -> Any:
  try:
    return ast.literal_eval(text)
  except (ValueError, SyntaxError):
    return text


def _coerce(value: Any, current: Any, key: str) -> Any:
  if isinstance(current, bool):
    if isinstance(value, str) and value.lower() in ("true", "false"):
      return value.lower() == "true"
    if not isinstance(value, bool):
      raise ValueError(f"override {key}: expected true/false, got {value!r}")
    return value
  if isinstance(current, float) and isinstance(value, int):
    return float(value)
  if isinstance(current, tuple) and isinstance(value, (list, tuple)):
    return tuple(value)
  if isinstance(current, str):
    return str(value)
  if type(value) is not type(current):
    raise ValueError(f"override {key}: expected {type(current).__name__}, got {value!r}")
  return value


def apply_overrides(cfg, overrides):
  """``overrides``: iterable of ``"section.field=value"`` strings."""
  for item in overrides:
    if "=" not in item:
      raise ValueError(f"override {item!r} is not of the form key=value")
    key, text = item.split("=", 1)
    cfg = _replace_path(cfg, key.split("."), _parse_value(text), key)
  return cfg


def _replace_path(node, path, value, key):
  names = {f.name for f in dataclasses.fields(node)}
  if path[0] not in names:
    raise ValueError(f"override {key}: {type(node).__name__} has no field {path[0]!r} "
                     f"(fields: {', '.join(sorted(names))})")
  current = getattr(node, path[0])
  if len(path) == 1:
    if dataclasses.is_dataclass(current):
      raise ValueError(f"override {key}: {path[0]!r} is a section, name one of its fields")
    return dataclasses.replace(node, **{path[0]: _coerce(value, current, key)})
  if not dataclasses.is_dataclass(current):
    raise ValueError(f"override {key}: {path[0]!r} is not a section")
  return dataclasses.replace(node, **{path[0]: _replace_path(current, path[1:], value, key)})


def to_dict(cfg) -> dict:
  return dataclasses.asdict(cfg)


def from_dict(data: dict) -> Config:
  def build(cls, values):
    kwargs = {}
    for f in dataclasses.fields(cls):
      if f.name not in values:
        continue
      v = values[f.name]
      if dataclasses.is_dataclass(f.default):
        v = build(type(f.default), v)
      elif isinstance(f.default, tuple):
        v = tuple(v)
      kwargs[f.name] = v
    return cls(**kwargs)
  return build(Config, data)


def model_fingerprint(cfg: Config) -> str:
  """A hash of everything that changes the shapes or meaning of the saved variables."""
  text = json.dumps(dataclasses.asdict(cfg.model), sort_keys=True)
  return hashlib.sha256(text.encode()).hexdigest()[:16]
