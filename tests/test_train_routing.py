"""Gradient routing: one backward of the routed sum gives each group exactly the gradient of its own loss.

Gradients run eagerly: on tiny inputs op-by-op dispatch is far cheaper than compiling each variant with jit
(the jitted step itself is exercised by test_train_step.py).
"""
import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from delightmono_jax.ops import geometry, losses, metrics
from delightmono_jax.train import step as step_lib
from delightmono_jax.ops.images import to_float
from delightmono_jax.train.step import model_outputs
from delightmono_jax.train.state import merge_variables, split_variables
from tests.train_fixtures import random_batch, tiny_setup

# The paper's Eq. (overall), written here independently of the code's table.
PAPER_GROUP_TERMS = {
    "depth": ("pe_image", "pe_reflectance", "degradation", "smoothness"),
    "pose": ("pe_image", "pe_reflectance"),
    "reflectance": ("reconstruction",),
    "illumination": ("reconstruction", "ratio"),
}


def _group_loss(terms, loss_cfg, group):
  return sum(getattr(loss_cfg, f"w_{t}") * terms[t] for t in PAPER_GROUP_TERMS[group] if t in terms)


def _assert_trees_close(a, b, atol=1e-6, rtol=1e-4):
  for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True):
    np.testing.assert_allclose(np.asarray(x), np.asarray(y), atol=atol, rtol=rtol)


@pytest.fixture(scope="module")
def full_model():
  cfg, networks, variables = tiny_setup()
  params, stats = split_variables(variables)
  return cfg, networks, params, stats, random_batch(), jax.random.PRNGKey(3)


def _routed_grads(cfg, networks, params, stats, batch, rng, routed=True):
  return jax.grad(lambda p: step_lib.loss_and_aux(p, stats, batch, rng, networks, cfg, routed)[0])(params)


def _own_grad(cfg, networks, params, stats, batch, rng, group):
  def loss(group_params):
    _, (terms, _) = step_lib.loss_and_aux({**params, group: group_params}, stats, batch, rng, networks, cfg,
                                          routed=False)
    return _group_loss(terms, cfg.loss, group)
  return jax.grad(loss)(params[group])


def test_each_group_gets_exactly_the_gradient_of_its_own_loss(full_model):
  cfg, networks, params, stats, batch, rng = full_model
  routed = _routed_grads(cfg, networks, params, stats, batch, rng)
  for group in PAPER_GROUP_TERMS:
    own = _own_grad(cfg, networks, params, stats, batch, rng, group)
    assert any(float(jnp.abs(x).max()) > 0 for x in jax.tree.leaves(own)), group
    _assert_trees_close(routed[group], own)


def test_without_routing_the_sum_would_leak_gradients(full_model):
  """The proof above can fail: the unrouted sum gives the reflectance net L_pe^R's gradient and the depth net
  L_rec's."""
  cfg, networks, params, stats, batch, rng = full_model
  leaky = _routed_grads(cfg, networks, params, stats, batch, rng, routed=False)
  for group in ("reflectance", "depth"):
    own = _own_grad(cfg, networks, params, stats, batch, rng, group)
    diff = max(float(jnp.abs(a - b).max()) for a, b in zip(jax.tree.leaves(leaky[group]), jax.tree.leaves(own)))
    assert diff > 1e-6, group


def test_reflectance_gradient_is_exactly_zero_without_reconstruction():
  cfg, networks, variables = tiny_setup(use_reconstruction=False)
  params, stats = split_variables(variables)
  grads = _routed_grads(cfg, networks, params, stats, random_batch(), jax.random.PRNGKey(0))
  for leaf in jax.tree.leaves(grads["reflectance"]):
    assert float(jnp.abs(leaf).max()) == 0.0


def _monodepth2_loss(params, stats, batch, rng, networks, cfg):
  """Monodepth2's loss written directly from the ops: 4 scales upsampled, min reprojection + automask, smoothness."""
  outputs, _ = model_outputs(networks, cfg, merge_variables(params, stats), batch, train=True)
  frames = to_float(batch["images"])
  target = frames[:, 0]
  total = 0.0
  keys = jax.random.split(rng, 8)
  for i, s in enumerate(cfg.model.scales):
    disp = outputs["disps"][s]
    up = jax.image.resize(disp, (disp.shape[0], 32, 32, 1), "linear")
    _, depth = metrics.disp_to_depth(up, cfg.model.min_depth, cfg.model.max_depth)
    warped = [geometry.inverse_warp(frames[:, j], depth, outputs["T"][j - 1], batch["K"])[0] for j in (1, 2)]
    errors = jnp.concatenate([losses.photometric_error(w, target) for w in warped], -1)
    identity = jnp.concatenate([losses.photometric_error(frames[:, j], target) for j in (1, 2)], -1)
    reproj = jnp.mean(losses.min_reprojection(errors, identity, keys[2 * i]))
    small = target.reshape(target.shape[0], 32 // 2**s, 2**s, 32 // 2**s, 2**s, 3).mean((2, 4))
    norm = disp / (disp.mean((1, 2, 3), keepdims=True) + 1e-7)
    total = total + reproj + 1e-3 * losses.smoothness_loss(norm, small) / 2**s
  return total / len(cfg.model.scales)


def test_with_all_delightmono_terms_off_depth_and_pose_get_monodepth2_gradients():
  cfg, networks, variables = tiny_setup(use_pe_reflectance=False, use_degradation=False, use_reconstruction=False,
                                        use_ratio=False)
  params, stats = split_variables(variables)
  batch, rng = random_batch(), jax.random.PRNGKey(1)
  routed = _routed_grads(cfg, networks, params, stats, batch, rng)
  reference = jax.grad(_monodepth2_loss)(params, stats, batch, rng, networks, cfg)
  for group in ("depth", "pose"):
    _assert_trees_close(routed[group], reference[group])
  for group in ("reflectance", "illumination"):
    assert all(float(jnp.abs(x).max()) == 0.0 for x in jax.tree.leaves(routed[group]))


# Distinct weights, so that a weight applied to the wrong term changes the step's gradient.
DISTINCT_WEIGHTS = {"w_pe_image": 1.1, "w_smoothness": 2e-3, "w_pe_reflectance": 0.7, "w_degradation": 1.3,
                    "w_reconstruction": 0.6, "w_ratio": 1.9}


def test_each_term_reaches_exactly_the_groups_the_paper_gives_it():
  """A term that stops reaching one of its groups (a stray stop-gradient) or reaches another (a missing one) fails
  here even where the group's other terms keep its total gradient nonzero; and the step's gradient is the weighted
  sum of the terms' own, each with its own weight."""
  cfg, networks, variables = tiny_setup(**DISTINCT_WEIGHTS)
  params, stats = split_variables(variables)
  batch, rng = random_batch(), jax.random.PRNGKey(5)

  def term_grad(name):
    return jax.grad(lambda p: step_lib.loss_and_aux(p, stats, batch, rng, networks, cfg)[1][0][name])(params)

  per_term = {name: term_grad(name) for name in ("pe_image", "pe_reflectance", "degradation", "smoothness",
                                                 "reconstruction", "ratio")}
  for name, grads in per_term.items():
    reached = {g for g in grads if any(float(jnp.abs(x).max()) > 0 for x in jax.tree.leaves(grads[g]))}
    assert reached == {g for g, terms in PAPER_GROUP_TERMS.items() if name in terms}, name
  routed = _routed_grads(cfg, networks, params, stats, batch, rng)
  weighted = jax.tree.map(lambda *g: sum(DISTINCT_WEIGHTS[f"w_{n}"] * x for n, x in zip(per_term, g)),
                          *per_term.values())
  # Summed term by term, float32 cancellation leaves noise of ~1e-4 of a group's largest gradient (in leaves whose
  # exact gradient is ~0, as biases before a BatchNorm); a wrong weight is off by >= 10 % of its term's share.
  for group in routed:
    scale = max(float(np.abs(y).max()) for y in jax.tree.leaves(weighted[group]))
    for x, y in zip(jax.tree.leaves(routed[group]), jax.tree.leaves(weighted[group]), strict=True):
      np.testing.assert_allclose(np.asarray(x), np.asarray(y), rtol=0, atol=1e-3 * scale)


def test_the_deferred_reflectance_backward_changes_no_gradient_loss_or_statistic():
  """With ``train.remat`` the reflectance group's gradient is a second pass that recomputes its net (step.py):
  every group's gradient, the loss, each term and the statistics are those of the one routed backward, jitted
  too (the optimisation barrier ordering the passes is an XLA op). ``L_rec`` over all scales reads every depth.
  """
  cfg, networks, variables = tiny_setup(reconstruction_scales="all", **DISTINCT_WEIGHTS)
  deferred = dataclasses.replace(cfg, train=dataclasses.replace(cfg.train, remat="nothing_saveable"))
  assert step_lib.defers_reflectance_backward(deferred) and not step_lib.defers_reflectance_backward(cfg)
  params, stats = split_variables(variables)
  batch, rng = random_batch(), jax.random.PRNGKey(7)
  jitted = jax.jit(step_lib.routed_gradients, static_argnums=(4, 5))
  for run in (step_lib.routed_gradients, jitted):
    *one, one_grads = run(params, stats, batch, rng, networks, cfg)
    *two, two_grads = run(params, stats, batch, rng, networks, deferred)
    _assert_trees_close(one, two, atol=1e-6, rtol=1e-5)
    assert any(float(jnp.abs(x).max()) > 0 for x in jax.tree.leaves(two_grads["reflectance"]))
    # float32 reordering moves a gradient by up to ~1e-5 of its group's largest; a lost weight or a leaking
    # crossing moves it by the size of a term's share
    for group in one_grads:
      scale = max(float(jnp.abs(x).max()) for x in jax.tree.leaves(one_grads[group]))
      _assert_trees_close(one_grads[group], two_grads[group], atol=1e-4 * scale, rtol=0)
