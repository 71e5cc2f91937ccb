"""The matrix-vector sums against float64 numpy, and their non-finite propagation (the train step's guard)."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from delightmono_jax.ops.reductions import column_sum, sum_of_squares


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
