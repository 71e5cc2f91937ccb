"""The model side of evaluation and prediction: images -> disparity, depth, reflectance, light field, poses
(``models.delightmono.forward`` in inference mode).

One ``jax.jit`` program per batch shape (callers pad the last batch so that a run compiles once); the variables
are an argument, not a constant folded into the program.
"""
import functools
from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np

from delightmono_jax import config as config_lib
from delightmono_jax import models
from delightmono_jax.data import enhance
from delightmono_jax.models import delightmono
from delightmono_jax.ops.flip_tta import post_process_disparity
from delightmono_jax.ops.images import to_float
from delightmono_jax.ops.metrics import disp_to_depth
from delightmono_jax.reuse import reused

InferenceFn = Callable[[np.ndarray], dict]
PoseFn = Callable[[np.ndarray], np.ndarray]
OUTPUTS = ("depth", "reflectance", "illumination")   # each runs its own network


def inference_fn(networks, model_cfg, outputs=OUTPUTS, flip_tta: bool = False):
  """-> jitted ``f(variables, images)`` computing ``outputs`` (a subset of ``OUTPUTS``) and nothing else.

  ``flip_tta``: the disparity is Monodepth2's post-processing (:mod:`delightmono_jax.ops.flip_tta`) of the
  predictions for the images and for their horizontal flips, both from one forward of the depth net; the
  reflectance and the light field are those of the images alone.

  Args (of ``f``): variables: the four groups (``models.init_variables`` layout); images: [B, H, W, 3] uint8 or
  float in [0, 1] (H, W multiples of 32).
  Returns (of ``f``): with "depth", "disp": scaled disparity [B, H, W, 1] (``disp_to_depth`` with the model's depth
  range) and "depth": 1 / disp [B, H, W, 1]; with "reflectance", R [B, H, W, 3]; with "illumination", "light": L
  [B, H, W, 1]; all float32.

  The same arguments give the same function, so a second call in one process (another predictor, evaluation after
  training) runs what the first compiled instead of tracing it again.
  """
  unknown = set(outputs) - set(OUTPUTS)
  if unknown or not outputs:
    raise ValueError(f"outputs {tuple(outputs)}: expected some of {OUTPUTS}")
  return _inference_fn(networks, model_cfg, tuple(outputs), bool(flip_tta))


@reused(maxsize=16)
def _inference_fn(networks, model_cfg, outputs: tuple, flip_tta: bool):
  def run(variables, images, needs):
    return delightmono.forward(networks, model_cfg, variables, images[:, None], False, needs)[0]

  def scaled_disparity(variables, images):
    batch = jnp.concatenate([images, images[:, :, ::-1]]) if flip_tta else images
    disp = disp_to_depth(run(variables, batch, delightmono.Needs())["disps"][0], model_cfg.min_depth,
                         model_cfg.max_depth)[0]
    if not flip_tta:
      return disp
    return post_process_disparity(disp[:len(images)], disp[len(images):, :, ::-1])

  others = delightmono.Needs(depth=False, reflectance="target" if "reflectance" in outputs else "none",
                             light="illumination" in outputs)

  @jax.jit
  def apply(variables, images):
    images = to_float(images)
    result = {}
    if "depth" in outputs:
      result["disp"] = scaled_disparity(variables, images)
      result["depth"] = 1.0 / result["disp"]
    if others.reflectance != "none" or others.light:
      out = run(variables, images, others)
      if "reflectance" in outputs:
        result["reflectance"] = out["reflectance"][0]
      if "illumination" in outputs:
        result["light"] = out["light"]
    return result

  return apply


def pose_fn(networks):
  """-> jitted ``f(variables, pairs) -> rel [B, 4, 4]`` for pairs ``[I_k, I_{k+1}]`` ([B, H, W, 6] uint8 or float,
  the earlier frame's channels first, as in training): ``rel`` maps camera k+1 points into camera k
  (``pose_eval``'s relative convention). That is the model's ``T`` with ``I_{k+1}`` the target and ``I_k`` its
  source at offset -1 (the pair in the same temporal order, the pose net's transform inverted)."""

  @jax.jit
  def apply(variables, pairs):
    frames = jnp.stack([pairs[..., 3:], pairs[..., :3]], axis=1)
    needs = delightmono.Needs(depth=False, pose_offsets=(0, -1))
    return delightmono.forward(networks, None, variables, frames, False, needs)[0]["T"][0]

  return apply


def check_variables(networks, variables, height: int, width: int, source: str = "checkpoint") -> None:
  """Raises ValueError naming the first group/path whose shape differs from what ``networks`` expect."""
  expected = jax.eval_shape(functools.partial(models.init_variables, networks, height=height, width=width),
                            jax.random.key(0))
  for group, tree in expected.items():
    if group not in variables:
      raise ValueError(f"{source}: variable group {group!r} missing (found {sorted(variables)}); expected the four "
                       f"groups {sorted(expected)}")
    want = {jax.tree_util.keystr(p): v.shape for p, v in jax.tree_util.tree_leaves_with_path(tree)}
    have = {jax.tree_util.keystr(p): np.shape(v) for p, v in jax.tree_util.tree_leaves_with_path(variables[group])}
    for path, shape in want.items():
      if path not in have:
        raise ValueError(f"{source}: {group}{path} missing; the checkpoint was written for another model config")
      if tuple(have[path]) != tuple(shape):
        raise ValueError(f"{source}: {group}{path} has shape {tuple(have[path])}, the config's model expects "
                         f"{tuple(shape)}; the checkpoint was written for another model config")
    extra = sorted(set(have) - set(want))
    if extra:
      raise ValueError(f"{source}: {group} has variables the config's model lacks ({extra[0]}, ...); the checkpoint "
                       "was written for another model config")


def make_predictor(cfg, variables, source: str = "variables", outputs=OUTPUTS, flip_tta: bool = False) -> InferenceFn:
  """Config + variables -> ``predict(images [B, H, W, 3]) -> dict of numpy arrays`` (see :func:`inference_fn`); the
  images are enhanced first as the config's ``data.enhance`` says (``data/enhance.py``), as in training."""
  cfg = config_lib.resolve(cfg)
  networks = models.build_networks(cfg.model)
  check_variables(networks, variables, cfg.data.height, cfg.data.width, source)
  apply = inference_fn(networks, cfg.model, outputs, flip_tta)
  device_variables = jax.device_put(variables)
  enhancer = enhance.from_config(cfg.data)

  def predict(images):
    return jax.device_get(apply(device_variables, images if enhancer is None else enhancer(images)))

  return predict


def make_pose_predictor(cfg, variables, source: str = "variables", check: bool = True) -> PoseFn:
  """Config + variables -> ``predict_pose(pairs [B, H, W, 6]) -> rel [B, 4, 4]`` numpy (see :func:`pose_fn`);
  ``check=False`` when :func:`make_predictor` has already checked the same variables. Both frames of a pair are
  enhanced as the config says."""
  networks = models.build_networks(cfg.model)
  if check:
    check_variables(networks, variables, cfg.data.height, cfg.data.width, source)
  apply = pose_fn(networks)
  device_variables = jax.device_put(variables)
  enhancer = enhance.from_config(cfg.data)

  def predict_pose(pairs):
    if enhancer is not None:
      pairs = np.concatenate([enhancer(pairs[..., :3]), enhancer(pairs[..., 3:])], axis=-1)
    return np.asarray(jax.device_get(apply(device_variables, pairs)))

  return predict_pose


def _restore(checkpoint: str):
  from delightmono_jax.train.checkpoint import restore_for_inference  # training code only when a checkpoint is used
  return restore_for_inference(checkpoint)


def load_predictor(checkpoint: str, outputs=OUTPUTS, flip_tta: bool = False):
  """A training workdir or checkpoint directory -> (cfg, predict) via ``train.checkpoint.restore_for_inference``."""
  cfg, variables = _restore(checkpoint)
  return cfg, make_predictor(cfg, variables, source=f"checkpoint {checkpoint!r}", outputs=outputs, flip_tta=flip_tta)


def load_predictors(checkpoint: str, flip_tta: bool = False):
  """Like :func:`load_predictor`, -> (cfg, predict, predict_pose)."""
  cfg, variables = _restore(checkpoint)
  source = f"checkpoint {checkpoint!r}"
  return (cfg, make_predictor(cfg, variables, source=source, flip_tta=flip_tta),
          make_pose_predictor(cfg, variables, source=source, check=False))
