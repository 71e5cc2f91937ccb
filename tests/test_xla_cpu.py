"""The XLA:CPU forms of standard operations against their plain definitions: the matrix-vector sums against float64
numpy and their non-finite propagation (the train step's guard), training-mode batch norm with its hand-written
gradient against numpy and autodiff, the separable box filter against nine shifted slices, the border padding against
jnp.pad."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.test_util import check_grads

from delightmono_jax.xla_cpu import batch_norm_train, box_mean_3x3, column_sum, pad_spatial, sum_of_squares


@pytest.mark.parametrize("shape", [(), (7,), (5, 3), (3, 3, 6, 4), (1, 1, 16, 32)])
def test_sum_of_squares_matches_float64(shape):
  x = np.random.default_rng(len(shape)).normal(1.0, 2.0, shape).astype(np.float32)
  np.testing.assert_allclose(jax.jit(sum_of_squares)(jnp.asarray(x)), np.sum(x.astype(np.float64) ** 2), rtol=1e-5)


def test_column_sum_matches_float64():
  m = np.random.default_rng(0).normal(size=(37, 5)).astype(np.float32)
  np.testing.assert_allclose(column_sum(jnp.asarray(m)), m.astype(np.float64).sum(0), rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_one_non_finite_element_makes_the_sum_of_squares_non_finite(bad):
  x = np.zeros((3, 3, 8, 8), np.float32)
  x[2, 1, 5, 3] = bad
  assert not np.isfinite(float(jax.jit(sum_of_squares)(jnp.asarray(x))))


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


def test_box_mean_is_the_mean_of_the_nine_reflection_padded_neighbours_and_differentiable():
  x = np.random.default_rng(4).normal(size=(2, 5, 7, 3)).astype(np.float32)
  padded = np.pad(x, ((0, 0), (1, 1), (1, 1), (0, 0)), mode="reflect")
  expected = sum(padded[:, i:i + 5, j:j + 7] for i in range(3) for j in range(3)) / 9.0
  np.testing.assert_allclose(box_mean_3x3(jnp.asarray(x)), expected, rtol=1e-5, atol=1e-6)
  check_grads(box_mean_3x3, (jnp.asarray(x),), order=1, modes=["rev"], atol=1e-2, rtol=1e-2)


@pytest.mark.parametrize("mode", ["edge", "reflect"])
@pytest.mark.parametrize("p", [1, 4])
@pytest.mark.parametrize("height", [1, 2, 7])   # maps no taller than the padding: the decoders' coarsest on tiny inputs
def test_pad_spatial_is_jnp_pad_in_value_and_gradient(mode, p, height):
  x = jax.random.normal(jax.random.key(0), (2, height, 9, 3))
  reference = lambda y: jnp.pad(y, ((0, 0), (p, p), (p, p), (0, 0)), mode=mode)
  np.testing.assert_array_equal(np.asarray(pad_spatial(x, p, mode)), np.asarray(reference(x)))
  cotangent = jax.random.normal(jax.random.key(1), reference(x).shape)
  ours = jax.vjp(lambda y: pad_spatial(y, p, mode), x)[1](cotangent)[0]
  np.testing.assert_allclose(np.asarray(ours), np.asarray(jax.vjp(reference, x)[1](cotangent)[0]), atol=1e-5)
  check_grads(lambda y: pad_spatial(y, p, mode), (x,), order=1, modes=["rev"])


def test_pad_spatial_refuses_an_unknown_mode():
  with pytest.raises(ValueError, match="'wrap'"):
    pad_spatial(jnp.zeros((1, 4, 4, 1)), 1, "wrap")
