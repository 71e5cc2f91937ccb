"""Batch normalisation in training mode, with a hand-written gradient whose reductions are matrix-vector products.

Autodiffed batch norm sums ``[M, C]`` activations over M (the statistics, the scale/bias gradients) through
XLA:CPU's slow reduce-window trees; ``reductions.column_sum`` runs them at memory speed.
"""
import functools

import jax

from delightmono_jax.ops.reductions import column_sum


def _statistics(x: jax.Array):
  rows = x.reshape(-1, x.shape[-1])
  n = rows.shape[0]
  mean = column_sum(rows) / n
  centred = rows - mean
  var = column_sum(centred * centred) / n   # two-pass, as torch: E[x^2] - mean^2 cancels on small batches
  return rows, centred, mean, var


@functools.partial(jax.custom_vjp, nondiff_argnums=(3,))
def batch_norm_train(x: jax.Array, scale: jax.Array, bias: jax.Array, epsilon: float):
  """``x [..., C]`` normalised by its batch statistics over all but the last axis.

  Returns ``(y [..., C], mean [C], var [C])`` with ``y = (x - mean) / sqrt(var + epsilon) * scale + bias`` and the
  biased variance (torch's BatchNorm2d in training mode). Differentiable in all three outputs.
  """
  return _forward(x, scale, bias, epsilon)[0]


def _forward(x, scale, bias, epsilon):
  rows, centred, mean, var = _statistics(x)
  inv = jax.lax.rsqrt(var + epsilon)
  y = centred * (inv * scale) + bias
  return (y.reshape(x.shape), mean, var), (centred, inv, scale)


def _backward(epsilon, residuals, cotangents):
  centred, inv, scale = residuals
  g_y, g_mean, g_var = cotangents
  n, channels = centred.shape
  g = g_y.reshape(n, channels)
  xhat = centred * inv
  d_bias = column_sum(g)
  d_scale = column_sum(g * xhat)
  d_x = (scale * inv / n) * (n * g - d_bias - xhat * d_scale) + g_mean / n + (2.0 / n) * g_var * centred
  return d_x.reshape(g_y.shape), d_scale, d_bias


batch_norm_train.defvjp(_forward, _backward)
