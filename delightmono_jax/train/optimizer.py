"""One Adam per parameter group (``optax.partition`` on the top-level group names), staircase decay by epoch;
leaves the config keeps fixed (``model.vit.finetune``) get no update and no Adam state."""
from typing import Callable

import jax
import optax

_FIXED = "fixed"


def fixed_leaves(model_cfg) -> Callable[[str, tuple], bool] | None:
  """-> ``fixed(group, path)``: whether ``model.vit.finetune`` keeps a leaf (its path of names inside the group's
  params) at its initial value: the ViT depth encoder's leaves with "freeze_encoder", all of them but the low-rank
  adapters with "lora"; None when every leaf trains (the optimiser state then has no part for fixed leaves, as
  before fine-tuning modes existed, so that earlier checkpoints resume)."""
  mode = model_cfg.vit.finetune if model_cfg.depth_backbone == "vit" else "all"
  if mode == "all":
    return None

  def fixed(group: str, path: tuple) -> bool:
    if group != "depth" or path[0] != "encoder":
      return False
    return mode == "freeze_encoder" or path[-1] not in ("lora_a", "lora_b")
  return fixed


def learning_rate_schedule(optim_cfg, steps_per_epoch: int) -> optax.Schedule:
  """``lr * decay_factor ** floor(step / (decay_every_epochs * steps_per_epoch))``."""
  return optax.exponential_decay(optim_cfg.learning_rate,
                                 transition_steps=optim_cfg.decay_every_epochs * steps_per_epoch,
                                 decay_rate=optim_cfg.decay_factor, staircase=True)


def make_optimizer(optim_cfg, groups, steps_per_epoch: int, frozen=(),
                   fixed: Callable[[str, tuple], bool] | None = None) -> optax.GradientTransformation:
  """Each group gets its own Adam state (b1, b2 from the config) over the same schedule; ``frozen`` groups (those
  no enabled term trains, whose Adam update would be exactly zero) and the leaves ``fixed(group, path)`` names
  (``fixed_leaves``) get none and are left unchanged."""
  schedule = learning_rate_schedule(optim_cfg, steps_per_epoch)

  def group_tx():
    chain = [optax.clip_by_global_norm(optim_cfg.grad_clip_norm)] if optim_cfg.grad_clip_norm > 0 else []
    return optax.chain(*chain, optax.adam(schedule, b1=optim_cfg.b1, b2=optim_cfg.b2))

  def labels(params):
    def label(group, path):
      return _FIXED if fixed is not None and fixed(group, tuple(getattr(k, "key", k) for k in path)) else group
    return {group: jax.tree_util.tree_map_with_path(lambda path, _, g=group: label(g, path), params[group])
            for group in params}

  transforms = {group: optax.set_to_zero() if group in frozen else group_tx() for group in groups}
  return optax.partition({**transforms, **({_FIXED: optax.set_to_zero()} if fixed is not None else {})}, labels)
