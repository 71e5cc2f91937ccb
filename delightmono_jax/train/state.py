"""The train state: every group's params and BatchNorm statistics, the optimiser state, step and RNG."""
import flax.struct
import jax
import optax


@flax.struct.dataclass
class TrainState:
  step: jax.Array                 # int32 scalar: optimiser steps taken
  params: dict                    # {group: params}
  batch_stats: dict               # {group: batch_stats} for the groups with BatchNorm
  opt_state: optax.OptState
  rng: jax.Array                  # raw uint32 key; the step's key is fold_in(rng, step)


def split_variables(variables: dict) -> tuple[dict, dict]:
  """``{group: {'params', 'batch_stats'?}}`` -> (params by group, batch_stats by group)."""
  params = {g: v["params"] for g, v in variables.items()}
  stats = {g: v["batch_stats"] for g, v in variables.items() if "batch_stats" in v}
  return params, stats


def merge_variables(params: dict, batch_stats: dict) -> dict:
  return {g: {"params": p, **({"batch_stats": batch_stats[g]} if g in batch_stats else {})}
          for g, p in params.items()}


def create_train_state(variables: dict, tx: optax.GradientTransformation, rng: jax.Array) -> TrainState:
  params, stats = split_variables(variables)
  return TrainState(step=jax.numpy.zeros((), jax.numpy.int32), params=params, batch_stats=stats,
                    opt_state=tx.init(params), rng=rng)
