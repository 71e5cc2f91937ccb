"""Smooth seeded noise: sums of random sinusoids (random Fourier features), cheap to evaluate in jit.

A ``FourierBank`` of K components over D-dimensional points (mm) evaluates
``sum_k a_k sin(w_k . p + phi_k)``; its magnitude is bounded by ``sum_k |a_k|``, which the ray caster uses as an
exact bracket. Multi-octave banks halve the wavelength per octave.
"""
from typing import NamedTuple

import jax.numpy as jnp
import numpy as np


class FourierBank(NamedTuple):
  frequencies: np.ndarray   # [K, D] angular frequencies, rad/mm
  phases: np.ndarray        # [K] rad
  amplitudes: np.ndarray    # [K]


def fast_sin(x):
  """sin(x) to 6e-6 from a degree-9 polynomial after range reduction.

  XLA's CPU sin is ~15x slower than this fused polynomial; the renderer evaluates millions per frame.
  """
  z = x - (2 * np.pi) * jnp.floor(x * (0.5 / np.pi) + 0.5)
  z = jnp.where(z > 0.5 * np.pi, np.pi - z, jnp.where(z < -0.5 * np.pi, -np.pi - z, z))
  z2 = z * z
  return z * (1 + z2 * (-1 / 6 + z2 * (1 / 120 + z2 * (-1 / 5040 + z2 / 362880))))


def fast_cos(x):
  return fast_sin(x + 0.5 * np.pi)


def fourier_noise(bank: FourierBank, points):
  """points [..., D] (mm) -> [...] noise value."""
  # Unrolled over the (few) components: XLA fuses the whole sum into one loop over the points, 3x faster than
  # a matmul or a broadcast reduction on CPU.
  total = 0.0
  for k in range(bank.phases.shape[0]):
    phase = bank.phases[k]
    for d in range(points.shape[-1]):
      phase = phase + points[..., d] * bank.frequencies[k, d]
    total = total + bank.amplitudes[k] * fast_sin(phase)
  return total


def fourier_noise_grad(bank: FourierBank, points):
  """points [..., D] (mm) -> gradient of the noise [..., D]."""
  grads = [0.0] * points.shape[-1]
  for k in range(bank.phases.shape[0]):
    phase = bank.phases[k]
    for d in range(points.shape[-1]):
      phase = phase + points[..., d] * bank.frequencies[k, d]
    slope = bank.amplitudes[k] * fast_cos(phase)
    grads = [g + slope * bank.frequencies[k, d] for d, g in enumerate(grads)]
  return jnp.stack(grads, axis=-1)


def sample_octaves(rng: np.random.Generator, dims: int, longest: float, octaves: int, per_octave: int,
                   amplitude: float, persistence: float = 0.5) -> FourierBank:
  """A multi-octave bank whose amplitudes sum to ``amplitude`` (its bound).

  Octave o has wavelength ``longest / 2**o`` (jittered by +-20 %), random directions and phases, and amplitude
  weight ``persistence**o``.
  """
  count = octaves * per_octave
  octave = np.repeat(np.arange(octaves), per_octave)
  wavelength = longest / 2.0 ** octave * rng.uniform(0.8, 1.2, count)
  direction = rng.normal(size=(count, dims))
  direction /= np.linalg.norm(direction, axis=1, keepdims=True)
  weights = persistence ** octave * rng.uniform(0.7, 1.3, count)
  return FourierBank(
      frequencies=(2 * np.pi / wavelength[:, None] * direction).astype(np.float32),
      phases=rng.uniform(0, 2 * np.pi, count).astype(np.float32),
      amplitudes=(amplitude * weights / weights.sum()).astype(np.float32))


def bound(bank: FourierBank) -> float:
  """The largest |noise| the bank can reach."""
  return float(np.abs(bank.amplitudes).sum())


def to_json(bank: FourierBank) -> dict:
  return {name: np.asarray(value).tolist() for name, value in bank._asdict().items()}
