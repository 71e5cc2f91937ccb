"""``train.remat``: rematerialised networks have the same parameters and give the same outputs, gradients and
batch statistics, in less memory."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from delightmono_jax import config, models
from delightmono_jax.errors import UserError
from delightmono_jax.xla_cpu import compiler_options

SIZE = 32


def _flat(tree):
  return np.concatenate([np.ravel(x) for x in jax.tree.leaves(tree)])


def _networks(remat):
  cfg = config.ModelConfig(reflectance_channels=16)
  networks = models.build_networks(cfg, remat)
  return {"depth": networks.depth, "reflectance": networks.reflectance}


def _loss_fn(network, variables, images):
  """A scalar of every output (a fixed random projection), with the updated batch statistics as aux."""
  def loss(params):
    out, updates = network.apply({**variables, "params": params}, images, train=True, mutable=["batch_stats"])
    leaves = jax.tree.leaves(out)
    projections = [jax.random.normal(jax.random.key(i), x.shape) for i, x in enumerate(leaves)]
    return sum(jnp.sum(x * p) for x, p in zip(leaves, projections)), updates
  return loss


@pytest.mark.parametrize("group", ["depth", "reflectance"])
def test_remat_gives_the_same_gradients_and_statistics_in_less_memory(group):
  images = jax.random.uniform(jax.random.key(1), (2, SIZE, SIZE, 3))
  plain = _networks("none")[group]
  variables = plain.init(jax.random.key(0), images, train=False)
  results, temp_bytes = {}, {}
  for policy in ("none", "nothing_saveable"):
    network = _networks(policy)[group]
    rematted = network.init(jax.random.key(0), images, train=False)
    assert jax.tree.structure(rematted) == jax.tree.structure(variables)
    for a, b in zip(jax.tree.leaves(rematted), jax.tree.leaves(variables)):
      np.testing.assert_array_equal(a, b)
    fn = jax.jit(jax.value_and_grad(_loss_fn(network, variables, images), has_aux=True),
                 compiler_options=compiler_options(policy, jax.devices()[0].platform))
    compiled = fn.lower(variables["params"]).compile()
    temp_bytes[policy] = compiled.memory_analysis().temp_size_in_bytes
    results[policy] = compiled(variables["params"])
  (loss, updates), grads = results["none"]
  (other_loss, other_updates), other_grads = results["nothing_saveable"]
  np.testing.assert_allclose(float(other_loss), float(loss), rtol=1e-6)
  for a, b in zip(jax.tree.leaves(other_updates), jax.tree.leaves(updates), strict=True):
    np.testing.assert_allclose(a, b, rtol=1e-6, atol=1e-7)
  reference, other = _flat(grads), _flat(other_grads)
  assert np.linalg.norm(reference) > 0
  assert np.linalg.norm(other - reference) <= 1e-5 * np.linalg.norm(reference)
  assert temp_bytes["nothing_saveable"] < temp_bytes["none"], temp_bytes


def test_an_unknown_remat_policy_is_refused_by_name():
  with pytest.raises(UserError, match="train.remat"):
    config.load_config("delightmono_r18", ["train.remat='everything'"])
  with pytest.raises(ValueError, match="remat policy 'everything'"):
    models.build_networks(config.ModelConfig(), "everything")
