"""Training-mode batch norm with its hand-written gradient, against numpy and against autodiff."""
import jax
import jax.numpy as jnp
import numpy as np
from jax.test_util import check_grads

from delightmono_jax.ops.normalization import batch_norm_train


def _inputs(shape=(3, 5, 4, 6), seed=0):
  rng = np.random.default_rng(seed)
  x = rng.normal(2.0, 3.0, shape).astype(np.float32)
  scale = rng.uniform(0.5, 1.5, shape[-1]).astype(np.float32)
  bias = rng.normal(size=shape[-1]).astype(np.float32)
  return x, scale, bias


def test_batch_norm_matches_a_float64_reference():
  x, scale, bias = _inputs()
  y, mean, var = batch_norm_train(jnp.asarray(x), jnp.asarray(scale), jnp.asarray(bias), 1e-5)
  x64 = x.astype(np.float64).reshape(-1, x.shape[-1])
  ref_mean, ref_var = x64.mean(0), x64.var(0)   # biased, as torch normalises
  np.testing.assert_allclose(mean, ref_mean, rtol=1e-5, atol=1e-5)
  np.testing.assert_allclose(var, ref_var, rtol=1e-5)
  ref_y = (x64 - ref_mean) / np.sqrt(ref_var + 1e-5) * scale + bias
  np.testing.assert_allclose(np.asarray(y).reshape(-1, x.shape[-1]), ref_y, rtol=1e-4, atol=1e-4)


def _autodiff_reference(x, scale, bias, epsilon):
  mean = jnp.mean(x, axis=(0, 1, 2))
  var = jnp.mean((x - mean) ** 2, axis=(0, 1, 2))
  return (x - mean) / jnp.sqrt(var + epsilon) * scale + bias, mean, var


def test_hand_written_gradient_equals_autodiff_of_the_formula():
  x, scale, bias = (jnp.asarray(a) for a in _inputs(seed=1))
  rng = np.random.default_rng(2)
  weights = [jnp.asarray(rng.normal(size=s), jnp.float32) for s in (x.shape, scale.shape, scale.shape)]

  def loss(fn):
    # All three outputs carry a cotangent, so the mean and variance paths of the gradient are checked too.
    return lambda *a: sum(jnp.sum(o * w) for o, w in zip(fn(*a, 1e-5), weights))

  ours = jax.grad(loss(batch_norm_train), argnums=(0, 1, 2))(x, scale, bias)
  reference = jax.grad(loss(_autodiff_reference), argnums=(0, 1, 2))(x, scale, bias)
  for a, b in zip(ours, reference):
    np.testing.assert_allclose(a, b, rtol=1e-4, atol=1e-4 * float(jnp.max(jnp.abs(b))))


def test_gradient_against_finite_differences():
  x, scale, bias = (jnp.asarray(a) for a in _inputs((2, 3, 3, 2), seed=3))
  check_grads(lambda a, s, b: batch_norm_train(a, s, b, 1e-3), (x, scale, bias), order=1, modes=("rev",),
              atol=2e-2, rtol=2e-2, eps=1e-2)
