"""Sums as matrix-vector products.

XLA:CPU lowers a large reduction (``jnp.sum`` over an activation or a weight tensor) to a slow tree of
reduce-windows; the same sum as a matrix-vector product runs at memory speed (batch norm, the gradient norms;
``python -m benchmarks.layers`` measures both).
"""
import jax
import jax.numpy as jnp


def column_sum(m: jax.Array) -> jax.Array:
  """``[M, C] -> [C]`` sum over rows."""
  return jnp.ones((m.shape[0],), m.dtype) @ m


def sum_of_squares(x: jax.Array) -> jax.Array:
  """``sum(x ** 2)`` over all elements, as a scalar of x's dtype (inf or NaN where any element is not finite).

  Row sums ``m @ ones`` first: faster here than column sums for weight-shaped tensors.
  """
  rows = x.reshape(-1, x.shape[-1]) if x.ndim else x.reshape(1, 1)
  return jnp.sum((rows * rows) @ jnp.ones((rows.shape[1],), x.dtype))
