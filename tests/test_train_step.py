"""The jitted train step: it learns, it guards against non-finite values, it keeps BatchNorm state."""
import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import optax

from delightmono_jax.models import GROUPS
from delightmono_jax.train import loss_terms
from delightmono_jax.train.optimizer import make_optimizer
from delightmono_jax.train.state import create_train_state
from delightmono_jax.train.step import loss_and_aux, make_train_step
from tests.tiny_networks import tiny_networks
from tests.train_fixtures import random_batch, tiny_setup


def _state(cfg, variables, lr=None):
  optim = dataclasses.replace(cfg.optim, learning_rate=lr) if lr else cfg.optim
  tx = make_optimizer(optim, GROUPS, steps_per_epoch=100)
  return tx, create_train_state(variables, tx, jax.random.PRNGKey(0))


def test_step_lowers_the_photometric_loss_and_updates_every_group():
  cfg, networks, variables = tiny_setup()
  tx, state = _state(cfg, variables, lr=3e-3)
  initial = jax.tree.map(np.asarray, state.params)
  initial_stats = jax.tree.map(np.asarray, state.batch_stats)
  step = make_train_step(networks, cfg, tx)
  batch = random_batch()
  losses = []
  for _ in range(25):
    state, metrics = step(state, batch)
    losses.append(float(metrics["loss/pe_image"]))
    assert bool(metrics["finite"])
  assert np.mean(losses[-3:]) < 0.9 * np.mean(losses[:3]), losses
  assert int(state.step) == 25
  for group in GROUPS:
    moved = max(float(np.abs(np.asarray(a) - b).max())
                for a, b in zip(jax.tree.leaves(state.params[group]), jax.tree.leaves(initial[group])))
    assert moved > 0, group
  for group in state.batch_stats:
    moved = max(float(np.abs(np.asarray(a) - b).max())
                for a, b in zip(jax.tree.leaves(state.batch_stats[group]), jax.tree.leaves(initial_stats[group])))
    assert moved > 0, group


def _random_gradients(params, count: int, scales=None) -> list:
  """``count`` gradients like ``params``, normal, step k's multiplied by ``scales[k]``."""
  leaves, treedef = jax.tree.flatten(params)
  rng = np.random.default_rng(0)
  scales = scales or [1.0] * count
  return [jax.tree.unflatten(treedef, [jnp.asarray(scale * rng.normal(size=x.shape), x.dtype) for x in leaves])
          for scale in scales]


def _applied(tx, params, gradients, group=None):
  """The updates of the last of ``gradients``, applied in order from ``tx``'s initial state (of ``group``'s params
  alone when given)."""
  opt_state = tx.init(params)
  for grads in gradients:
    updates, opt_state = tx.update(grads if group is None else grads[group], opt_state, params)
  return updates


def _assert_close_trees(a, b, rtol=1e-5):
  for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True):
    np.testing.assert_allclose(np.asarray(x), np.asarray(y), rtol=rtol, atol=1e-12)


def _relative_difference(a, b) -> float:
  return max(float(np.abs(np.asarray(x) - y).max() / np.abs(np.asarray(y)).max())
             for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True))


def test_optimiser_state_is_per_group_adam_with_the_configured_betas():
  cfg, _, variables = tiny_setup()
  tx, state = _state(cfg, variables)
  inner = state.opt_state.inner_states
  assert set(inner) == set(GROUPS)
  # the staircase: lr x 0.3 after decay_every_epochs * steps_per_epoch steps
  from delightmono_jax.train.optimizer import learning_rate_schedule
  schedule = learning_rate_schedule(cfg.optim, steps_per_epoch=100)
  np.testing.assert_allclose([schedule(0), schedule(999), schedule(1000), schedule(2000)],
                             [1e-4, 1e-4, 3e-5, 9e-6], rtol=1e-6)
  # three updates of different gradients: the betas shape the moments (one update of a constant gradient is
  # -lr sign(g) whatever they are)
  params = state.params
  gradients = _random_gradients(params, 3)
  for b1, b2 in ((cfg.optim.b1, cfg.optim.b2), (0.5, 0.6)):
    optim = dataclasses.replace(cfg.optim, b1=b1, b2=b2)
    ours = _applied(make_optimizer(optim, GROUPS, steps_per_epoch=100), params, gradients)
    for group in GROUPS:
      _assert_close_trees(ours[group], _applied(optax.adam(1e-4, b1=b1, b2=b2), params[group], gradients, group))
  default = _applied(optax.adam(1e-4), params["pose"], gradients, "pose")   # optax's betas, not the paper's
  paper = _applied(tx, params, gradients)["pose"]
  assert _relative_difference(paper, default) > 1e-3


def test_gradient_clipping_is_by_each_group_s_global_norm():
  cfg, _, variables = tiny_setup()
  params = create_train_state(variables, make_optimizer(cfg.optim, GROUPS, 100), jax.random.PRNGKey(0)).params
  gradients = _random_gradients(params, 2, scales=[100.0, 0.01])   # the first clipped, the second not
  optim = dataclasses.replace(cfg.optim, grad_clip_norm=1.0)
  ours = _applied(make_optimizer(optim, GROUPS, steps_per_epoch=100), params, gradients)
  for group in GROUPS:
    clipped = optax.chain(optax.clip_by_global_norm(1.0), optax.adam(1e-4, b1=cfg.optim.b1, b2=cfg.optim.b2))
    _assert_close_trees(ours[group], _applied(clipped, params[group], gradients, group))
  unclipped = _applied(make_optimizer(cfg.optim, GROUPS, steps_per_epoch=100), params, gradients)
  assert _relative_difference(ours["depth"], unclipped["depth"]) > 0.1   # and clipping changed it


def test_non_finite_step_leaves_the_state_unchanged_and_names_the_term():
  cfg, networks, variables = tiny_setup()
  tx, state = _state(cfg, variables)
  before = jax.tree.map(np.asarray, (state.params, state.batch_stats, state.opt_state))
  batch = dict(random_batch())
  batch["K"] = batch["K"].copy()
  batch["K"][0, 0, 0] = np.nan   # a broken intrinsics row poisons the warps
  step = make_train_step(networks, cfg, tx)
  state, metrics = step(state, batch)
  assert not bool(metrics["finite"])
  assert not bool(metrics["finite/pe_image"]) and bool(metrics["finite/ratio"])
  # params, BatchNorm statistics and Adam moments alike: NaN moments would poison every later step
  for a, b in zip(jax.tree.leaves((state.params, state.batch_stats, state.opt_state)), jax.tree.leaves(before),
                  strict=True):
    np.testing.assert_array_equal(np.asarray(a), b)
  assert int(state.step) == 1
  # the next good batch trains from there as from a fresh state at the same step (its random draws fold in the step)
  fresh = _state(cfg, tiny_setup()[2])[1]   # the same initial variables, not donated yet
  fresh, _ = step(fresh.replace(step=fresh.step + 1), random_batch())
  good, _ = step(state, random_batch())
  assert all(np.isfinite(np.asarray(x)).all() for x in jax.tree.leaves((good.params, good.opt_state)))
  _assert_close_trees(good.params, fresh.params, rtol=1e-4)


def test_tiny_networks_follow_the_model_interface():
  networks = tiny_networks()
  cfg, _, variables = tiny_setup()
  assert set(variables) == set(GROUPS) and "batch_stats" not in variables["reflectance"]
  assert networks.depth.apply(variables["depth"], jnp.zeros((1, 32, 32, 3)), train=False)[3].shape == (1, 4, 4, 1)


def test_groups_no_enabled_term_trains_are_frozen_without_optimiser_state():
  off = dict(use_pe_reflectance=False, use_degradation=False, use_reconstruction=False, use_ratio=False)
  cfg, networks, variables = tiny_setup(**off)
  frozen = loss_terms.idle_groups(cfg.loss)
  assert frozen == ("reflectance", "illumination")
  assert loss_terms.idle_groups(tiny_setup()[0].loss) == ()
  tx = make_optimizer(cfg.optim, GROUPS, steps_per_epoch=100, frozen=frozen)
  state = create_train_state(variables, tx, jax.random.PRNGKey(0))
  initial = jax.tree.map(np.asarray, state.params)
  state, _ = make_train_step(networks, cfg, tx)(state, random_batch())
  for group in GROUPS:
    moved = [float(np.abs(np.asarray(a) - b).max())
             for a, b in zip(jax.tree.leaves(state.params[group]), jax.tree.leaves(initial[group]))]
    assert (max(moved) == 0) == (group in frozen), group
  # No Adam moments are kept for the frozen groups: the optimiser state holds only depth's and pose's.
  moment_leaves = sum(x.size for x in jax.tree.leaves(state.opt_state) if x.ndim > 0)
  trained = sum(x.size for g in ("depth", "pose") for x in jax.tree.leaves(state.params[g]))
  assert moment_leaves == 2 * trained


def test_grad_norm_metrics_are_the_norms_of_each_groups_gradient():
  cfg, networks, variables = tiny_setup()
  tx, state = _state(cfg, variables)
  batch = random_batch()
  rng = jax.random.fold_in(state.rng, state.step)   # the step's own loss rng
  grads = jax.grad(lambda p: loss_and_aux(p, state.batch_stats, batch, rng, networks, cfg)[0])(state.params)
  _, metrics = make_train_step(networks, cfg, tx)(state, batch)
  for group in GROUPS:
    expected = np.sqrt(sum(np.sum(np.asarray(g, np.float64) ** 2) for g in jax.tree.leaves(grads[group])))
    assert expected > 0, group
    np.testing.assert_allclose(float(metrics[f"grad_norm/{group}"]), expected, rtol=1e-4)
    assert bool(metrics[f"finite/grad_{group}"])


def test_the_step_weighs_l_dg_by_its_warm_up_at_the_state_s_step():
  """``loss.degradation_start_step`` 1: step 0 gives the depth group the gradient without ``L_dg``, step 1 with it."""
  cfg, networks, variables = tiny_setup(degradation_start_step=1)
  tx, state = _state(cfg, variables)
  batch = random_batch()
  without = dataclasses.replace(cfg, loss=dataclasses.replace(cfg.loss, w_degradation=0.0))

  def depth_norm(c, step):
    rng = jax.random.fold_in(state.rng, step)
    grads = jax.grad(lambda p: loss_and_aux(p, state.batch_stats, batch, rng, networks, c)[0])(state.params)
    return np.sqrt(sum(np.sum(np.asarray(g, np.float64) ** 2) for g in jax.tree.leaves(grads["depth"])))

  expected = [depth_norm(without, 0), depth_norm(cfg, 1)]
  assert abs(expected[1] - expected[0]) > 1e-2 * expected[1]    # L_dg's share of the gradient is visible
  step = make_train_step(networks, cfg, tx)
  at_one = jax.tree.map(jnp.array, state).replace(step=state.step + 1)   # copies: the step donates its state
  norms = [float(step(s, batch)[1]["grad_norm/depth"]) for s in (state, at_one)]
  np.testing.assert_allclose(norms, expected, rtol=1e-4)
