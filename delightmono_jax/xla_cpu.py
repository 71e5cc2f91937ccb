"""Standard operations written the way XLA:CPU runs them fast: each computes exactly the textbook operation (the tests
compare each with it), in a form chosen by measurement (benchmarks/RESULTS.md, "Train step", what changed).

- Sums as matrix-vector products: XLA:CPU lowers a large ``jnp.sum`` to a tree of reduce-windows; a product with a
  ones vector runs at memory speed (batch norm's statistics and gradients, the step's gradient norms).
- Batch norm in training mode with a hand-written gradient whose reductions are such products.
- The ResNet stem's max pool as strided slices: its gradient is elementwise selects, where ``nn.max_pool``'s goes
  through select-and-scatter.
- SSIM's 3x3 box filter as two separable reduce-window sums.

``python -m benchmarks.layers`` measures each against the plain form, side by side. And one compiler option:
rematerialisation (``train.remat``) needs ``compiler_options`` to have any effect on XLA:CPU.
"""
import functools

import jax
import jax.numpy as jnp


def column_sum(m: jax.Array) -> jax.Array:
  """``[M, C] -> [C]`` sum over rows."""
  return jnp.ones((m.shape[0],), m.dtype) @ m


def sum_of_squares(x: jax.Array) -> jax.Array:
  """``sum(x ** 2)`` over all elements, as a scalar of x's dtype (inf or NaN where any element is not finite).

  Row sums ``m @ ones`` first: faster than column sums for weight-shaped tensors.
  """
  rows = x.reshape(-1, x.shape[-1]) if x.ndim else x.reshape(1, 1)
  return jnp.sum((rows * rows) @ jnp.ones((rows.shape[1],), x.dtype))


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
  return _batch_norm_forward(x, scale, bias, epsilon)[0]


def _batch_norm_forward(x, scale, bias, epsilon):
  rows, centred, mean, var = _statistics(x)
  inv = jax.lax.rsqrt(var + epsilon)
  y = centred * (inv * scale) + bias
  return (y.reshape(x.shape), mean, var), (centred, inv, scale)


def _batch_norm_backward(epsilon, residuals, cotangents):
  centred, inv, scale = residuals
  g_y, g_mean, g_var = cotangents
  n, channels = centred.shape
  g = g_y.reshape(n, channels)
  xhat = centred * inv
  d_bias = column_sum(g)
  d_scale = column_sum(g * xhat)
  d_x = (scale * inv / n) * (n * g - d_bias - xhat * d_scale) + g_mean / n + (2.0 / n) * g_var * centred
  return d_x.reshape(g_y.shape), d_scale, d_bias


batch_norm_train.defvjp(_batch_norm_forward, _batch_norm_backward)


def max_pool_3x3_stride2(x):
  """torch ``MaxPool2d(3, stride=2, padding=1)`` on [B,H,W,C], separably: the max of three column-strided slices of
  the input padded with -inf, then of three row-strided slices of that.

  Ties get split gradients instead of torch's first-index choice; after a ReLU the tied values are zeros, whose
  gradient the ReLU drops, so the networks' gradients agree.
  """
  _, height, width, _ = x.shape
  out_h, out_w = (height - 1) // 2 + 1, (width - 1) // 2 + 1
  padded = jnp.pad(x, ((0, 0), (1, 1), (1, 1), (0, 0)), constant_values=-jnp.inf)
  columns = functools.reduce(jnp.maximum, [padded[:, :, j:j + 2 * out_w - 1:2] for j in range(3)])
  return functools.reduce(jnp.maximum, [columns[:, i:i + 2 * out_h - 1:2] for i in range(3)])


def _pad_axis(x, p, axis, mode):
  n = x.shape[axis]
  if mode == "reflect" and p >= n:   # numpy's repeated reflection, only on maps no wider than the padding
    return jnp.pad(x, [(p, p) if a == axis else (0, 0) for a in range(x.ndim)], mode="reflect")
  take = lambda start, stop: jax.lax.slice_in_dim(x, start, stop, axis=axis)
  if mode == "edge":
    before = jnp.repeat(take(0, 1), p, axis=axis)
    after = jnp.repeat(take(n - 1, n), p, axis=axis)
  else:
    before = jax.lax.rev(take(1, p + 1), (axis,))
    after = jax.lax.rev(take(n - p - 1, n - 1), (axis,))
  return jnp.concatenate([before, x, after], axis=axis)


def pad_spatial(x: jax.Array, p: int, mode: str) -> jax.Array:
  """``jnp.pad(x, ((0, 0), (p, p), (p, p), (0, 0)), mode)`` on ``[B, H, W, C]`` for ``mode`` "edge" or "reflect", as
  slices and concatenations.

  The same values; but jnp.pad's transpose builds all-zero padded maps that depend on no input, which XLA
  schedules at the start of the step and keeps live to the end (four of the reflectance net's 64-channel maps,
  967 MiB at 256x320 batch 12: benchmarks/RESULTS.md, "Rematerialisation"). This one's transpose is slices and
  sums of the cotangent.
  """
  if mode not in ("edge", "reflect"):
    raise ValueError(f"pad_spatial mode {mode!r}: expected 'edge' or 'reflect'")
  return _pad_axis(_pad_axis(x, p, 1, mode), p, 2, mode)


def box_mean_3x3(x: jax.Array) -> jax.Array:
  """3x3 mean with reflection padding 1 on ``[B, H, W, C]`` (same size out), as two separable window sums."""
  x = pad_spatial(x, 1, "reflect")
  x = jax.lax.reduce_window(x, 0.0, jax.lax.add, (1, 3, 1, 1), (1, 1, 1, 1), "VALID")
  x = jax.lax.reduce_window(x, 0.0, jax.lax.add, (1, 1, 3, 1), (1, 1, 1, 1), "VALID")
  return x / 9.0


# XLA:CPU expands jax.checkpoint's optimization barriers before its common-subexpression elimination, which then
# merges the recomputed activations back into the forward pass's: rematerialisation does nothing (the compiled
# program has the same convolutions and the same memory as without it; docs/library_facts.md). Skipping that one
# pass keeps the barriers, and the recomputation.
KEEP_REMAT_BARRIERS = {"xla_disable_hlo_passes": "cse_barrier_expander"}


def compiler_options(remat: str, platform: str) -> dict | None:
  """The ``jax.jit`` compiler options of a training program with ``train.remat = remat`` on ``platform``
  ("cpu", "gpu", "tpu"): :data:`KEEP_REMAT_BARRIERS` for a rematerialised program on CPU, else none (the GPU and
  TPU pipelines keep the barriers through their own passes)."""
  return KEEP_REMAT_BARRIERS if remat != "none" and platform == "cpu" else None
