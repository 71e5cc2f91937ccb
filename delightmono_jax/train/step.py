"""The joint train step: the model's forward, the loss terms by name, the routed backward, per-group updates.

``stop_gradient`` routing (see ``loss_terms``) makes one ``jax.grad`` of the summed loss give each parameter group
exactly the gradient of its own terms; ``tests/test_train_routing.py`` proves it against ``jax.grad`` of each group's
loss alone. With ``train.remat`` the reflectance group's gradient is a pass of its own, for memory
(``routed_gradients``). A step whose loss or gradient is not finite leaves params, statistics and optimiser state
unchanged (the step counter still advances past the batch) and its metrics say which term or group failed; a group's
gradient counts as finite when its squared norm is, which one pass gives for both the check and the ``grad_norm``
metric.
"""
import functools

import jax
import jax.numpy as jnp
import optax

from delightmono_jax import config as config_lib

from delightmono_jax.models import delightmono
from delightmono_jax.ops import geometry
from delightmono_jax.ops.masks import field_of_view
from delightmono_jax.train import loss_terms
from delightmono_jax.train.sharding import data_sharded, replicated
from delightmono_jax.train.state import TrainState, merge_variables
from delightmono_jax.xla_cpu import compiler_options, sum_of_squares


def model_outputs(networks, cfg, variables, batch: dict, train: bool) -> tuple[dict, dict]:
  """The model's forward on a training batch: the jittered frames in, what the enabled terms read out (``T`` from
  the ground-truth poses under ``train.pose_source = "ground_truth"``)."""
  transforms = None
  if cfg.train.pose_source == "ground_truth":
    transforms = geometry.relative_transforms(batch["pose_gt"], cfg.train.ground_truth_pose_scale)
  return delightmono.forward(networks, cfg.model, variables, batch["images_aug"], train,
                             delightmono.Needs.for_training(cfg), transforms=transforms,
                             fov=field_of_view(batch))


def _loss_terms_outputs(params, batch_stats, batch, rng, networks, cfg, routed, step):
  outputs, new_stats = model_outputs(networks, cfg, merge_variables(params, batch_stats), batch, True)
  terms = loss_terms.compute_terms(outputs, batch, cfg, rng, routed)
  total = loss_terms.weighted_sum(terms, cfg.loss, loss_terms.TERMS, step)
  return total, (terms, {**batch_stats, **new_stats}, outputs)


def loss_and_aux(params, batch_stats, batch, rng, networks, cfg, routed: bool = True, step=None):
  """-> (total routed loss, (terms, new batch_stats)). ``routed=False`` drops the crossing stop-gradients (tests);
  ``step`` weighs ``L_dg`` by its warm-up (``loss_terms.weight``; None: the full weight)."""
  total, (terms, new_stats, _) = _loss_terms_outputs(params, batch_stats, batch, rng, networks, cfg, routed, step)
  return total, (terms, new_stats)


def defers_reflectance_backward(cfg) -> bool:
  """With ``train.remat``, the reflectance group's gradient is a second pass after the other groups' (below)."""
  return cfg.train.remat != "none" and cfg.loss.use_reconstruction


def _target_reflectance(reflectance_params, batch, networks, cfg):
  outputs, _ = delightmono.forward(networks, cfg.model, {"reflectance": {"params": reflectance_params}},
                                   batch["images_aug"], True, delightmono.Needs(depth=False, reflectance="target"))
  return outputs["reflectance"][0]


def _reflectance_gradient(reflectance_params, outputs, batch, networks, cfg):
  """The gradient of ``w_rec * L_rec``, the reflectance group's only term, recomputing the target's reflectance
  with the light field and depths of ``outputs`` as constants (the routed step's ``D`` and ``L`` carry none of it)."""
  def loss(p):
    return cfg.loss.w_reconstruction * loss_terms.reconstruction_term(
        _target_reflectance(p, batch, networks, cfg), outputs["light"], outputs["disps"], batch, cfg,
        jax.lax.stop_gradient)
  return jax.grad(loss)(reflectance_params)


def routed_gradients(params, batch_stats, batch, rng, networks, cfg, step=None):
  """-> (total, terms, new batch_stats, grads): each group's gradient of its own terms (``loss_terms``).

  One backward of the routed sum, or with ``defers_reflectance_backward`` two passes, the second ordered after the
  first by an optimisation barrier: the other groups' forward and backward (the reflectance net's forward in it
  without a gradient); the target's reflectance recomputed, and its net's backward. The full-resolution reflectance
  net's activations are then never live beside the other networks' (docs/networks.md, "Memory"); the gradients are
  the same (``tests/test_train_routing.py``). On XLA:CPU the barrier survives only with ``xla_cpu.compiler_options``,
  which the step compiles with under ``train.remat``.
  """
  if not defers_reflectance_backward(cfg):
    (total, (terms, new_stats)), grads = jax.value_and_grad(loss_and_aux, has_aux=True)(
        params, batch_stats, batch, rng, networks, cfg, True, step)
    return total, terms, new_stats, grads
  others = {g: p for g, p in params.items() if g != "reflectance"}
  (total, (terms, new_stats, outputs)), grads = jax.value_and_grad(
      lambda o: _loss_terms_outputs({**o, "reflectance": params["reflectance"]}, batch_stats, batch, rng, networks,
                                    cfg, True, step), has_aux=True)(others)
  # all of the first pass's results through the barrier: XLA would otherwise compute some of the loss values
  # late, keeping the warps and activations they read live through the reflectance net's pass
  total, terms, new_stats, outputs, grads, batch = jax.lax.optimization_barrier(
      (total, terms, new_stats, outputs, grads, batch))
  grads["reflectance"] = _reflectance_gradient(params["reflectance"], outputs, batch, networks, cfg)
  return total, terms, new_stats, grads


def _squared_norm(tree) -> jax.Array:
  """Not finite iff a leaf holds a NaN or inf (or the norm overflows float32: |g| > 1.8e19, divergence too)."""
  return sum((sum_of_squares(x) for x in jax.tree.leaves(tree)), jnp.zeros(()))


def train_step(state: TrainState, batch: dict, *, networks, cfg, tx) -> tuple[TrainState, dict]:
  rng = jax.random.fold_in(state.rng, state.step)
  total, terms, new_stats, grads = routed_gradients(state.params, state.batch_stats, batch, rng, networks, cfg,
                                                    state.step)
  squared_norms = {g: _squared_norm(grads[g]) for g in grads}
  grads_finite = {g: jnp.isfinite(v) for g, v in squared_norms.items()}
  terms_finite = {name: jnp.isfinite(value) for name, value in terms.items()}
  ok = jnp.all(jnp.stack([*grads_finite.values(), *terms_finite.values()]))

  def update(_):
    updates, new_opt_state = tx.update(grads, state.opt_state, state.params)
    return optax.apply_updates(state.params, updates), new_stats, new_opt_state

  # A conditional, not a select between old and new: the update then runs in place in the donated buffers
  # (selecting made XLA copy every optimiser-state leaf to keep the old values alive).
  params, batch_stats, opt_state = jax.lax.cond(
      ok, update, lambda _: (state.params, state.batch_stats, state.opt_state), None)
  new_state = state.replace(step=state.step + 1, params=params, batch_stats=batch_stats, opt_state=opt_state)
  metrics = {"loss": total, "finite": ok, **{f"loss/{k}": v for k, v in terms.items()},
             **{f"finite/{k}": v for k, v in terms_finite.items()},
             **{f"finite/grad_{k}": v for k, v in grads_finite.items()},
             **{f"grad_norm/{g}": jnp.sqrt(v) for g, v in squared_norms.items()}}
  return new_state, metrics


def make_train_step(networks, cfg, tx, mesh=None):
  """``jit``-compiled ``step(state, batch) -> (state, metrics)``; the state is donated. With ``mesh`` the batch is
  sharded on its ``data`` axis and the state replicated. With ``train.remat``, ``networks`` are built with it and the
  step compiles with the options that keep it on XLA:CPU (``xla_cpu.compiler_options``)."""
  fn = functools.partial(train_step, networks=networks, cfg=config_lib.resolve(cfg), tx=tx)
  platform = (mesh.devices.flat[0] if mesh is not None else jax.devices()[0]).platform
  options = compiler_options(cfg.train.remat, platform)
  if mesh is None:
    return jax.jit(fn, donate_argnums=0, compiler_options=options)
  rep = replicated(mesh)
  return jax.jit(fn, in_shardings=(rep, data_sharded(mesh)), out_shardings=(rep, rep), donate_argnums=0,
                 compiler_options=options)
