"""SCI's unsupervised loss (Ma et al., CVPR 2022): per stage ``1.5 * fidelity + smoothness``, summed over stages.

``fidelity(v, x) = mean((x - v)^2)``, the illumination ``x`` close to the stage's input ``v``. ``smoothness(v, x)``:
for each of the 24 neighbours ``o`` of a pixel in its 5x5 window, the mean over the pixels that have that neighbour
of ``w_o * sum_c |x_c(p + o) - x_c(p)|``, with ``w_o = exp(-||Y(v)(p + o) - Y(v)(p)||^2 / (2 sigma^2))`` on the
input's YCbCr (BT.601, [0, 1] scale), ``sigma`` = 10 as in SCI's code, so the weights are close to 1 and the term is
nearly a plain total variation over the window. SCI's code converts colours with a reshape of channel-first
tensors that mixes pixels across channels; here each pixel's RGB is converted.
"""
import jax.numpy as jnp

_YCBCR = jnp.array([[0.257, -0.148, 0.439], [0.564, -0.291, -0.368], [0.098, 0.439, -0.071]], jnp.float32)
_YCBCR_BIAS = jnp.array([16.0, 128.0, 128.0], jnp.float32) / 255.0
# one offset of each +-pair in the 5x5 window; o and -o give the same term, so each counts twice
HALF_WINDOW = ((1, 0), (0, 1), (1, 1), (1, -1), (2, 0), (0, 2), (2, 1), (2, -1), (1, 2), (1, -2), (2, 2), (2, -2))


def ycbcr(rgb):
  return rgb @ _YCBCR + _YCBCR_BIAS


def _pairs(x, dy: int, dx: int):
  """(x at p, x at p + (dy, dx)) over the pixels p that have that neighbour; dy >= 0."""
  h, w = x.shape[-3:-1]
  here = x[..., :h - dy, max(-dx, 0):w - max(dx, 0), :]
  there = x[..., dy:, max(dx, 0):w - max(-dx, 0), :]
  return here, there


def smoothness(v, x, sigma: float = 10.0):
  """``v``, ``x`` [..., H, W, 3] -> the scalar smoothness term (module docstring)."""
  colours = ycbcr(v)
  total = 0.0
  for dy, dx in HALF_WINDOW:
    a, b = _pairs(colours, dy, dx)
    weight = jnp.exp(-jnp.sum((b - a) ** 2, axis=-1) / (2.0 * sigma ** 2))
    xa, xb = _pairs(x, dy, dx)
    total = total + 2.0 * jnp.mean(weight * jnp.sum(jnp.abs(xb - xa), axis=-1))
  return total


def fidelity(v, x):
  return jnp.mean((x - v) ** 2)


def sci_loss(inputs, illuminations, fidelity_weight: float = 1.5, sigma: float = 10.0):
  """``inputs``, ``illuminations`` [S, B, H, W, 3] (``models.sci.SCI``'s outputs) -> the scalar loss."""
  return sum(fidelity_weight * fidelity(v, x) + smoothness(v, x, sigma) for v, x in zip(inputs, illuminations))
