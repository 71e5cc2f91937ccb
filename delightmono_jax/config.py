"""Experiment configuration as data.

A config file in ``configs/`` defines ``get_config() -> Config``. Every field can be overridden from the command
line with dotted ``key=value`` pairs (``loss.beta=0.3``, ``model.dtype=bfloat16``, ``data.height=128``), parsed as
Python literals where possible. ``load_config`` checks every field (``validate``: types, ranges, choices) and
fills the defaults that depend on the dataset (``resolve``), so a mistake fails before anything runs and the
resolved config is what runs, is printed and is saved. The model section is fingerprinted so that a checkpoint is
never resumed under a different model.
"""
import ast
import dataclasses
import hashlib
import importlib.util
import json
import math
import re
from typing import Any

from delightmono_jax import config_files
from delightmono_jax.errors import UserError


FINETUNE_MODES = ("all", "freeze_encoder", "lora")


@dataclasses.dataclass(frozen=True)
class ViTConfig:
  """The depth net's DINOv2 encoder and DPT decoder, for ``model.depth_backbone = "vit"`` (docs/networks.md,
  "ViT depth net"). Defaults: Depth Anything's ViT-B/14 with EndoDAC's decoder settings; ViT-S is dim 384, heads 6,
  dpt_features 64, dpt_channels (48, 96, 192, 384); ViT-L dim 1024, blocks 24, heads 16, feature_blocks
  (4, 11, 17, 23), dpt_features 256, dpt_channels (256, 512, 1024, 1024)."""
  dim: int = 768
  blocks: int = 12
  heads: int = 12
  patch_size: int = 14
  pretrain_grid: int = 37             # the position embeddings' square patch grid (DINOv2: 518 / 14)
  feature_blocks: tuple[int, ...] = (2, 5, 8, 11)   # 0-based blocks whose outputs the DPT decoder reads (EndoDAC)
  interpolate_offset: float = 0.1     # DINOv2's position-embedding resize by (n + 0.1) / grid; 0: by size (HF)
  dpt_features: int = 128
  dpt_channels: tuple[int, ...] = (96, 192, 384, 768)
  finetune: str = "all"               # all | freeze_encoder | lora (the encoder frozen but for its adapters)
  lora_rank: int = 4                  # EndoDAC's rank-4 adapters on each block's MLP
  lora_alpha: float = 1.0             # the adapters' update is scaled by alpha / rank (loralib's default alpha)
  lora_targets: tuple[str, ...] = ("fc1", "fc2")


@dataclasses.dataclass(frozen=True)
class ModelConfig:
  depth_backbone: str = "resnet"      # resnet: ResNet + Monodepth2 decoder; vit: DINOv2 + DPT (the vit section)
  depth_layers: int = 18              # ResNet depth of the depth encoder (18, 34, 50)
  pose_layers: int = 18
  illumination_layers: int = 18
  scales: tuple[int, ...] = (0, 1, 2, 3)
  pose_scale: float = 0.01            # Monodepth2; AF-SfMLearner uses 0.001
  min_depth: float = 0.1              # disparity range of the sigmoid head (docs/conventions.md)
  max_depth: float = 0.0              # 0: the protocol's model_max_depth (150 SCARED/Hamlyn, 100 synthetic)
  reflectance_channels: int = 64      # RetinexNet's decomposition net width
  reflectance_layers: int = 5
  dtype: str = "float32"              # compute dtype; "bfloat16" keeps f32 params and BatchNorm statistics
  # what the illumination net's outputs mean (docs/open_choices.md): where its light centre may lie,
  # centre = sigmoid * range - (range - 1) / 2 in frame fractions (1: inside the frame), and the length that
  # light-field distances are measured in: the frame's width, height or diagonal
  center_range: float = 1.0
  light_units: str = "width"
  vit: ViTConfig = ViTConfig()


@dataclasses.dataclass(frozen=True)
class LossConfig:
  """Weights and switches of every term (docs/losses.md); a switched-off term is not computed."""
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
  attenuation_depth: str = "mean_normalised"   # D / mean(D) per image (scale invariant), or "raw": D itself
  reconstruction_scales: str = "finest"        # the depth of L_rec: the finest scale's, or "all" (averaged over
                                               # every scale's upsampled depth); the degraded image: the finest
  degradation_form: str = "one_sided"          # |stopgrad(s(I_t)) - s(I_dg)|, or "two_sided" (no stop-gradient)
  degradation_scales: str = "all"              # L_dg over every scale's sigmoid disparity, or "finest"
  degradation_statistics: str = "separate"     # the degraded pass normalised by its own batch statistics, or
                                               # "joint": with the clean target's, in one pass that gives both
  degradation_start_step: int = 0              # L_dg's warm-up: its weight is 0 before this step and rises
  degradation_ramp_steps: int = 0              # linearly to w_degradation over this many steps (0: at once)
  ratio_image: str = "mean"                    # the grey image of L_ratio: "mean" of RGB, "luma" (Rec. 601), "max"
  ratio_hi: float = 95.0
  ratio_lo: float = 20.0
  ratio_eps: float = 1e-3
  mask_saturated: bool = False        # the photometric terms leave out pixels whose brightest channel reaches
  saturation_threshold: float = 0.98  # this value (specular highlights), in the target and in each source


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
  protocol: str = ""                  # evaluation protocol preset; "": the dataset's (eval.protocols.protocol_for)
  # image enhancement of every frame the networks see (data/enhance.py; the paper's Table 1 baselines):
  # none | clahe (OpenCV on Lab's L) | lime (Guo et al. 2017, the sped-up solver) | sci (Ma et al. 2022, a file
  # that `delightmono train-enhancer --method sci` writes)
  enhance: str = "none"
  clahe_clip_limit: float = 2.0
  clahe_tiles: int = 8
  lime_alpha: float = 0.15
  lime_gamma: float = 0.8
  lime_sigma: float = 2.0
  sci_weights: str = ""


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
  validate_every: int = 0             # steps; 0: at the end of each epoch (and always at the end of the run)
  val_max_batches: int = 0            # 0: the whole val split
  init_weights: str = ""              # an `import-weights` checkpoint to start from (ImageNet / Monodepth2)
  evaluate_test: bool = True          # evaluate the test split when training ends
  # "network": the pose net (the paper). "ground_truth": the synthetic endoscope's poses (poses.npy; an oracle for
  # studies, refused for other datasets): the pose net is then neither run nor trained.
  pose_source: str = "network"
  ground_truth_pose_scale: float = 0.01  # multiplies ground-truth translations into the depth net's units: the
                                         # sigmoid's 0.1-100 range then holds depths of 10-10000 mm
  # Rematerialisation (docs/networks.md, "Memory"): "none", or the jax.checkpoint policy for each residual block
  # of the ResNet encoders (transformer block of the ViT depth encoder) and each layer of the reflectance net, whose
  # activations the backward pass then recomputes: "nothing_saveable" (all of them), "dots_saveable" (keeps the
  # convolutions' outputs); and the reflectance net's backward as a pass of its own after the other groups'. Same
  # parameters, same result; not part of the model, so a run may resume with another setting.
  remat: str = "none"


@dataclasses.dataclass(frozen=True)
class Config:
  name: str = "delightmono_r18"
  model: ModelConfig = ModelConfig()
  loss: LossConfig = LossConfig()
  optim: OptimConfig = OptimConfig()
  data: DataConfig = DataConfig()
  train: TrainConfig = TrainConfig()


SECTIONS = (Config, ModelConfig, ViTConfig, LossConfig, OptimConfig, DataConfig, TrainConfig)


def load_config(path: str, overrides=()) -> Config:
  """Imports ``get_config()`` from a config file (or the shipped config named ``path``), applies ``key=value``
  overrides, validates and resolves."""
  return resolve(apply_overrides(from_file(path), overrides))


def from_file(path: str) -> Config:
  """``get_config()`` of a config file or of the shipped config named ``path``, as it returns it (no overrides, not
  resolved): what a config that builds on another starts from, e.g. ``config.from_file("delightmono_r18")``."""
  file = config_files.find(path)
  spec = importlib.util.spec_from_file_location(f"delightmono_config_{file.stem}", file)
  module = importlib.util.module_from_spec(spec)
  try:
    spec.loader.exec_module(module)
    if not hasattr(module, "get_config"):
      raise UserError(f"config file {path!r} defines no get_config()")
    cfg = module.get_config()
  except UserError:
    raise
  except SyntaxError as error:
    raise UserError(f"config file {path!r}, line {error.lineno}: {error.msg}") from error
  except Exception as error:  # the config file is the user's code: name what it did wrong, not our traceback
    raise UserError(f"config file {path!r}: {_explain_config_error(error)}") from error
  if not isinstance(cfg, Config):
    raise UserError(f"config file {path!r}: get_config() returned a {type(cfg).__name__}, expected a config.Config")
  return cfg


def _explain_config_error(error: Exception) -> str:
  """A dataclass's TypeError for an unknown field -> which section lacks it and its fields."""
  match = re.search(r"(\w+)\.__init__\(\) got an unexpected keyword argument '(\w+)'", str(error))
  sections = {cls.__name__: cls for cls in SECTIONS}
  if match and match.group(1) in sections:
    fields = sorted(f.name for f in dataclasses.fields(sections[match.group(1)]))
    return f"{match.group(1)} has no field {match.group(2)!r} (fields: {', '.join(fields)})"
  return f"{type(error).__name__}: {error}"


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
      raise UserError(f"override {key}: expected true/false, got {value!r}")
    return value
  if isinstance(current, float) and isinstance(value, int):
    return float(value)
  if isinstance(current, tuple) and isinstance(value, (list, tuple)):
    return tuple(value)
  if isinstance(current, str):
    return str(value)
  if type(value) is not type(current):
    raise UserError(f"override {key}: expected {type(current).__name__}, got {value!r}")
  return value


def apply_overrides(cfg, overrides):
  """``overrides``: iterable of ``"section.field=value"`` strings."""
  for item in overrides:
    if "=" not in item:
      raise UserError(f"override {item!r} is not of the form key=value")
    key, text = item.split("=", 1)
    cfg = _replace_path(cfg, key.split("."), _parse_value(text), key)
  return cfg


def _replace_path(node, path, value, key):
  names = {f.name for f in dataclasses.fields(node)}
  if path[0] not in names:
    raise UserError(f"override {key}: {type(node).__name__} has no field {path[0]!r} "
                     f"(fields: {', '.join(sorted(names))})")
  current = getattr(node, path[0])
  if len(path) == 1:
    if dataclasses.is_dataclass(current):
      raise UserError(f"override {key}: {path[0]!r} is a section, name one of its fields")
    return dataclasses.replace(node, **{path[0]: _coerce(value, current, key)})
  if not dataclasses.is_dataclass(current):
    raise UserError(f"override {key}: {path[0]!r} is not a section")
  return dataclasses.replace(node, **{path[0]: _replace_path(current, path[1:], value, key)})


def to_dict(cfg) -> dict:
  return dataclasses.asdict(cfg)


def from_dict(data: dict) -> Config:
  """A config dict (``to_dict``'s, also of earlier versions: ``loss.center_range`` moved to the model) -> Config."""
  data = {section: dict(values) if isinstance(values, dict) else values for section, values in data.items()}
  if "center_range" in data.get("loss", {}):
    data.setdefault("model", {})["center_range"] = data["loss"].pop("center_range")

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


# model fields added after checkpoints were written, with the behaviour those checkpoints had: at that value a field
# is left out of the fingerprint, so that the earlier checkpoints still resume
_LATER_MODEL_FIELDS = {"center_range": 1.0, "light_units": "width", "depth_backbone": "resnet"}


def model_fingerprint(cfg: Config) -> str:
  """A hash of everything that changes the shapes or meaning of the saved variables (of the resolved config, so
  that a default and the value it resolves to are the same model)."""
  model = dataclasses.asdict(resolve(cfg).model)
  if model["depth_backbone"] == "resnet":   # the vit section then builds nothing
    del model["vit"]
  model = {k: v for k, v in model.items() if _LATER_MODEL_FIELDS.get(k, object()) != v}
  text = json.dumps(model, sort_keys=True)
  return hashlib.sha256(text.encode()).hexdigest()[:16]


# --- validation -----------------------------------------------------------------------------------------------
def _at_least(low):
  return lambda v: v >= low, f">= {low}"


def _between(low, high):
  return lambda v: low <= v <= high, f"in [{low}, {high}]"


def _one_of(choices):
  return lambda v: v in choices, f"one of {', '.join(map(repr, choices))}"


def _multiple_of_32():
  return lambda v: v > 0 and v % 32 == 0, "a positive multiple of 32 (the encoder downsamples 5 times)"


def _rules() -> dict:
  """``section.field`` -> (check, what is allowed); a field without a rule: ints >= 0, floats finite."""
  from delightmono_jax.data.datasets import KINDS
  from delightmono_jax.data.enhance import METHODS
  from delightmono_jax.data.synthetic.presets import PRESETS
  from delightmono_jax.eval import protocols
  from delightmono_jax.models.layers import DTYPES, REMAT_POLICIES
  from delightmono_jax.models.resnet import ARCHITECTURES
  from delightmono_jax.models.vit import LORA_TARGETS
  layers = _one_of(tuple(sorted(ARCHITECTURES)))
  weights = {f"loss.{f.name}": _at_least(0.0) for f in dataclasses.fields(LossConfig) if f.name.startswith("w_")}
  return {
      "name": (lambda v: bool(v.strip()), "a non-empty name"),
      "model.depth_backbone": _one_of(("resnet", "vit")),
      "model.vit.dim": _at_least(1), "model.vit.blocks": _at_least(1), "model.vit.heads": _at_least(1),
      "model.vit.patch_size": _at_least(1), "model.vit.pretrain_grid": _at_least(1),
      "model.vit.feature_blocks": (lambda v: len(v) == 4, "4 block indices"),
      "model.vit.interpolate_offset": _between(0.0, 1.0),
      "model.vit.dpt_features": (lambda v: v >= 2 and v % 2 == 0, "an even number >= 2"),
      "model.vit.dpt_channels": (lambda v: len(v) == 4 and min(v) >= 1, "4 positive channel counts"),
      "model.vit.finetune": _one_of(FINETUNE_MODES),
      "model.vit.lora_rank": _at_least(1), "model.vit.lora_alpha": (lambda v: v > 0, "> 0"),
      "model.vit.lora_targets": (lambda v: len(v) > 0 and set(v) <= set(LORA_TARGETS),
                                 f"a non-empty subset of {LORA_TARGETS}"),
      "model.depth_layers": layers, "model.pose_layers": layers, "model.illumination_layers": layers,
      "model.scales": (lambda v: len(v) > 0 and v[0] == 0 and all(a < b for a, b in zip(v, v[1:])) and v[-1] <= 4,
                       "ascending distinct scales in 0..4, starting at 0 (the finest)"),
      "model.pose_scale": (lambda v: v > 0, "> 0"),
      "model.min_depth": (lambda v: v > 0, "> 0"),
      "model.max_depth": (lambda v: v >= 0, "0 (the protocol's) or > model.min_depth"),
      "model.reflectance_channels": _at_least(1), "model.reflectance_layers": _at_least(1),
      "model.dtype": _one_of(tuple(DTYPES)),
      "model.center_range": _at_least(1.0),
      "model.light_units": _one_of(("width", "height", "diagonal")),
      **weights,
      "loss.ssim_weight": _between(0.0, 1.0),
      "loss.beta": _at_least(0.0),
      "loss.attenuation_sign": _one_of((-1.0, 1.0)),
      "loss.attenuation_depth": _one_of(("mean_normalised", "raw")),
      "loss.reconstruction_scales": _one_of(("finest", "all")),
      "loss.degradation_form": _one_of(("one_sided", "two_sided")),
      "loss.degradation_scales": _one_of(("all", "finest")),
      "loss.degradation_statistics": _one_of(("separate", "joint")),
      "loss.degradation_start_step": _at_least(0), "loss.degradation_ramp_steps": _at_least(0),
      "loss.ratio_image": _one_of(("mean", "luma", "max")),
      "loss.ratio_hi": _between(0.0, 100.0), "loss.ratio_lo": _between(0.0, 100.0),
      "loss.ratio_eps": (lambda v: v > 0, "> 0"),
      "loss.saturation_threshold": (lambda v: 0 < v <= 1, "in (0, 1]"),
      "optim.learning_rate": (lambda v: v > 0, "> 0"),
      "optim.b1": (lambda v: 0 <= v < 1, "in [0, 1)"), "optim.b2": (lambda v: 0 <= v < 1, "in [0, 1)"),
      "optim.decay_factor": (lambda v: 0 < v <= 1, "in (0, 1]"),
      "optim.decay_every_epochs": _at_least(1), "optim.grad_clip_norm": _at_least(0.0),
      "data.dataset": _one_of(tuple(KINDS)),
      "data.synthetic_preset": _one_of(tuple(sorted(PRESETS))),
      "data.height": _multiple_of_32(), "data.width": _multiple_of_32(),
      "data.frame_offsets": (lambda v: len(set(v)) == len(v) >= 2 and v[0] == 0,
                             "distinct offsets, 0 (the target) first, then at least one source frame"),
      "data.prefetch": _at_least(1),
      "data.protocol": _one_of(("", *protocols.PRESETS)),
      "data.enhance": _one_of(METHODS),
      "data.clahe_clip_limit": (lambda v: v > 0, "> 0"), "data.clahe_tiles": _at_least(1),
      "data.lime_alpha": _at_least(0.0), "data.lime_gamma": (lambda v: v > 0, "> 0"),
      "data.lime_sigma": (lambda v: v > 0, "> 0"),
      "train.batch_size": _at_least(1), "train.epochs": _at_least(1), "train.log_every": _at_least(1),
      "train.keep_checkpoints": _at_least(1),
      "train.pose_source": _one_of(("network", "ground_truth")),
      "train.ground_truth_pose_scale": (lambda v: v > 0, "> 0"),
      "train.remat": _one_of(REMAT_POLICIES),
  }


def _type_problem(value, annotation) -> str | None:
  if annotation is bool:
    return None if isinstance(value, bool) else "true or false"
  if annotation is int:
    return None if isinstance(value, int) and not isinstance(value, bool) else "an integer"
  if annotation is float:
    ok = isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
    return None if ok else "a finite number"
  if annotation is str:
    return None if isinstance(value, str) else "a string"
  if annotation == tuple[str, ...]:
    ok = isinstance(value, (tuple, list)) and all(isinstance(v, str) for v in value)
    return None if ok else "a tuple of strings"
  ok = isinstance(value, (tuple, list)) and all(isinstance(v, int) and not isinstance(v, bool) for v in value)
  return None if ok else "a tuple of integers"


def _leaves(node, prefix=""):
  for f in dataclasses.fields(node):
    value = getattr(node, f.name)
    if dataclasses.is_dataclass(value):
      yield from _leaves(value, f"{prefix}{f.name}.")
    else:
      yield f"{prefix}{f.name}", value, f.type


def validate(cfg: Config) -> None:
  """Raises UserError naming every field whose value is of the wrong type or outside what is allowed."""
  rules, problems = _rules(), []
  for key, value, annotation in _leaves(cfg):
    problem = _type_problem(value, annotation)
    if problem is None and key in rules:
      check, allowed = rules[key]
      problem = None if check(value) else allowed
    elif problem is None and annotation is int and value < 0:
      problem = ">= 0"
    if problem:
      problems.append(f"{key}={value!r} (expected {problem})")
  if not problems and cfg.loss.ratio_lo >= cfg.loss.ratio_hi:
    problems.append(f"loss.ratio_lo={cfg.loss.ratio_lo!r} (expected < loss.ratio_hi={cfg.loss.ratio_hi!r})")
  if not problems and cfg.train.pose_source == "ground_truth" and cfg.data.dataset != "synthetic":
    problems.append(f"train.pose_source='ground_truth' (expected 'network' for data.dataset={cfg.data.dataset!r}: only "
                    "the synthetic endoscope has ground-truth poses)")
  vit = cfg.model.vit
  vit_ok = not vit.dim % vit.heads and 0 <= min(vit.feature_blocks) and max(vit.feature_blocks) < vit.blocks
  if not problems and cfg.model.depth_backbone == "vit" and not vit_ok:
    problems.append(f"model.vit: heads={vit.heads} must divide dim={vit.dim} and feature_blocks={vit.feature_blocks} "
                    f"must lie in 0..{vit.blocks - 1}")
  if not problems and cfg.model.depth_backbone == "vit" and max(cfg.model.scales) > 3:
    problems.append(f"model.scales={cfg.model.scales!r} (expected scales in 0..3 for model.depth_backbone='vit': the "
                    "DPT decoder has four)")
  if not problems and cfg.model.max_depth and cfg.model.max_depth <= cfg.model.min_depth:
    problems.append(f"model.max_depth={cfg.model.max_depth!r} (expected 0 or > model.min_depth="
                    f"{cfg.model.min_depth!r})")
  if problems:
    raise UserError(f"config {cfg.name!r}: {'; '.join(problems)}")


def _normalised(node):
  """Lists as tuples and integers of float fields as floats, so that equal configs print and hash the same."""
  values = {}
  for f in dataclasses.fields(node):
    value = getattr(node, f.name)
    if dataclasses.is_dataclass(value):
      value = _normalised(value)
    elif f.type is float:
      value = float(value)
    elif isinstance(value, list):
      value = tuple(value)
    values[f.name] = value
  return dataclasses.replace(node, **values)


def resolve(cfg: Config) -> Config:
  """Validates ``cfg`` and fills the defaults that depend on the dataset: ``data.protocol`` (""), then
  ``model.max_depth`` (0: the protocol's ``model_max_depth``). Resolving a resolved config changes nothing."""
  from delightmono_jax.eval import protocols
  validate(cfg)
  cfg = _normalised(cfg)
  protocol = protocols.protocol_for(cfg.data.dataset, cfg.data.protocol)
  model = cfg.model if cfg.model.max_depth else dataclasses.replace(cfg.model, max_depth=protocol.model_max_depth)
  cfg = dataclasses.replace(cfg, model=model, data=dataclasses.replace(cfg.data, protocol=protocol.name))
  validate(cfg)
  return cfg
