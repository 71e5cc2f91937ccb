"""Scene surfaces as implicit functions, and a vectorised ray caster.

Each surface defines ``h(p)`` over world points ``p [..., 3]`` (mm), positive in the free space the camera sits in,
zero on the tissue. The outward unit normal (pointing into the free space, so towards a camera that sees it) is
``grad h / |grad h|``.

- ``HeightField``: the open cavity, ``z = base + tilt . (x, y) + relief(x, y)`` with a multi-octave relief;
  the camera looks along +z from below it; ``h = base + tilt . (x, y) + relief(x, y) - z``.
- ``Tube``: the lumen around a wobbling centreline ``(cx(z), cy(z))``, radius ``radius * (1 + relief) - folds``
  with haustral folds (periodic ridges along z, three lobes around the circumference).

``first_crossing`` samples ``h`` at fixed depths along every ray at once (HeightField: evenly inside the exact
bracket given by the relief bound, the relief's sines stepped by a recurrence; Tube: geometrically spaced) and
finds the first sign change; ``refine_crossing`` refines it by false position (Illinois), so a plane is
intersected exactly. Ray casting is these two, each compiled on its own (render.py).
"""
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from delightmono_jax.data.synthetic import noise


class HeightField(NamedTuple):
  base: np.ndarray            # [] mm, mean height (z) of the tissue
  tilt: np.ndarray            # [2] dz/dx, dz/dy
  relief: noise.FourierBank   # 2-D bank over (x, y), mm
  relief_bound: np.ndarray    # [] sum |amplitudes|: the relief never exceeds it


class Tube(NamedTuple):
  radius: np.ndarray            # [] mm
  centre_x: noise.FourierBank   # 1-D bank over z: centreline x(z), mm
  centre_y: noise.FourierBank   # 1-D bank over z: centreline y(z), mm
  relief: noise.FourierBank     # 3-D bank over (radius cos, radius sin, z), fraction of the radius
  fold_period: np.ndarray       # [] mm between haustral folds
  fold_phase: np.ndarray        # [] rad
  fold_depth: np.ndarray        # [] fraction of the radius a fold protrudes inwards
  fold_sharpness: np.ndarray    # [] exponent of the ridge profile ((1 + cos) / 2)**k
  fold_lobes: np.ndarray        # [] fraction of the fold depth that varies around the circumference


def centreline(tube: Tube, z):
  """z [...] -> centreline (x, y) [..., 2]."""
  return jnp.stack([noise.fourier_noise(tube.centre_x, z[..., None]),
                    noise.fourier_noise(tube.centre_y, z[..., None])], axis=-1)


def implicit(surface, points):
  """The lumen's h(points [..., 3]) -> [...]: > 0 in free space, 0 on the tissue (mm, about the distance to it).

  The cavity's h is evaluated along rays (``_CavityRays``), where its phases are linear in the depth.
  """
  if isinstance(surface, Tube):
    z = points[..., 2]
    offset = points[..., :2] - centreline(surface, z)
    rho = jnp.sqrt(jnp.sum(offset ** 2, axis=-1) + 1e-12)
    cos, sin = offset[..., 0] / rho, offset[..., 1] / rho
    ring = jnp.stack([surface.radius * cos, surface.radius * sin, z], axis=-1)
    phase = 2 * jnp.pi * z / surface.fold_period + surface.fold_phase + 0.6 * noise.fast_sin(
        2 * jnp.pi * z / (3.7 * surface.fold_period))
    ridge = ((1 + noise.fast_cos(phase)) / 2) ** surface.fold_sharpness
    # cos(3 theta + 0.3 phase) from cos/sin of theta without atan2.
    cos3, sin3 = 4 * cos ** 3 - 3 * cos, 3 * sin - 4 * sin ** 3
    twist = 0.3 * phase
    lobes = 1 - surface.fold_lobes * (0.5 - 0.5 * (cos3 * noise.fast_cos(twist) - sin3 * noise.fast_sin(twist)))
    radius = surface.radius * (1 + noise.fourier_noise(surface.relief, ring)
                               - surface.fold_depth * ridge * lobes)
    return radius - rho
  raise ValueError(f"surface: expected a Tube, got {type(surface).__name__}")


def gradient(surface, points):
  """grad h at points [..., 3] as a list of three [...] components (unnormalised; the normal is grad / |grad|)."""
  if isinstance(surface, HeightField):
    slope = noise.fourier_noise_grad(surface.relief, points[..., :2])
    return [surface.tilt[0] + slope[..., 0], surface.tilt[1] + slope[..., 1], -jnp.ones_like(slope[..., 0])]
  grad = jax.grad(lambda p: jnp.sum(implicit(surface, p)))(points)
  return [grad[..., 0], grad[..., 1], grad[..., 2]]


def _march_range(surface, origins, directions, near, far):
  """Per-ray range [t0, t1] ([P] each) holding the first hit, and whether the ray can hit."""
  if isinstance(surface, HeightField):
    # The tissue lies between the planes base +- (bound + 1 mm): the bracket is exact.
    slope = directions[:, 2] - directions[:, :2] @ surface.tilt
    level = surface.base + origins[:, :2] @ surface.tilt - origins[:, 2]
    usable = slope > 1e-6
    slope = jnp.where(usable, slope, 1.0)
    t0 = jnp.maximum((level - surface.relief_bound - 1.0) / slope, near)
    t1 = jnp.minimum((level + surface.relief_bound + 1.0) / slope, far)
    return t0, t1, usable & (t1 > t0)
  ones = jnp.ones(origins.shape[0])
  return near * ones, far * ones, ones > 0


class _CavityRays(NamedTuple):
  """The cavity's h along each ray: ``h(t) = c0 + c1 t + sum_k a_k sin(alpha_k + beta_k t)`` ([P] each)."""
  c0: jax.Array
  c1: jax.Array
  alpha: list
  beta: list
  amplitudes: np.ndarray

  @classmethod
  def along(cls, surface: HeightField, origins, directions):
    bank = surface.relief
    c0 = surface.base + origins[:, 0] * surface.tilt[0] + origins[:, 1] * surface.tilt[1] - origins[:, 2]
    c1 = directions[:, 0] * surface.tilt[0] + directions[:, 1] * surface.tilt[1] - directions[:, 2]
    alpha = [bank.phases[k] + origins[:, 0] * w[0] + origins[:, 1] * w[1] for k, w in enumerate(bank.frequencies)]
    beta = [directions[:, 0] * w[0] + directions[:, 1] * w[1] for w in bank.frequencies]
    return cls(c0, c1, alpha, beta, bank.amplitudes)

  def value(self, t, sines):
    return self.c0 + self.c1 * t + sum(a * s for a, s in zip(self.amplitudes, sines))

  def at(self, t):
    return self.value(t, [noise.fast_sin(a + b * t) for a, b in zip(self.alpha, self.beta)])

  def march(self, t0, t1, samples: int):
    """h at ``samples`` even steps from t0 to t1.

    The sines advance by the Chebyshev recurrence ``sin(x + (i + 1) d) = 2 cos(d) sin(x + i d) - sin(x + (i - 1) d)``:
    two multiply-adds per component and step instead of a polynomial sine (the cast ran 6.7x faster when this
    replaced them). Its rounding only moves the bracket's end values by ~1e-6; the refinement evaluates h exactly.
    """
    step = (t1 - t0) / (samples - 1)
    previous = [noise.fast_sin(a + b * (t0 - step)) for a, b in zip(self.alpha, self.beta)]
    current = [noise.fast_sin(a + b * t0) for a, b in zip(self.alpha, self.beta)]
    twice_cos = [2 * noise.fast_cos(b * step) for b in self.beta]
    for i in range(samples):
      if i:
        previous, current = current, [c * s - p for c, s, p in zip(twice_cos, current, previous)]
      yield self.value(t0 + i * step, current)


class _Rays(NamedTuple):
  """The rays' march range and h along them."""
  t0: jax.Array        # [P] first sample depth
  t1: jax.Array        # [P] last sample depth
  usable: jax.Array    # [P] bool, the ray can hit
  h_at: object         # t [P] -> h at origins + t directions [P]
  cavity: object       # _CavityRays, or None for the lumen

  @classmethod
  def of(cls, surface, origins, directions, near, far):
    t0, t1, usable = _march_range(surface, origins, directions, near, far)
    if isinstance(surface, HeightField):
      cavity = _CavityRays.along(surface, origins, directions)
      return cls(t0, t1, usable, cavity.at, cavity)
    return cls(t0, t1, usable, lambda t: implicit(surface, origins + t[..., None] * directions), None)

  def sample_depth(self, i, samples: int):
    """Depth of march sample i (cavity: even steps; lumen: geometric steps)."""
    f = i / (samples - 1)
    return self.t0 + f * (self.t1 - self.t0) if self.cavity is not None else self.t0 * (self.t1 / self.t0) ** f


def first_crossing(surface, origins, directions, samples: int, near: float = 3.0, far: float = 300.0):
  """Index [P] int32 of the first of ``samples`` march depths inside the tissue; ``samples`` if none is.

  Index 0 (inside already at the first depth) is no valid first hit. One array out, so that XLA evaluates the
  march once per ray (with several outputs it fuses a copy of the march into each).
  """
  rays = _Rays.of(surface, origins, directions, near, far)
  none = jnp.full(rays.t0.shape, samples, jnp.int32)

  def step(i, index, h_t):
    return jnp.where((index == samples) & (h_t <= 0), i, index)

  if rays.cavity is not None:   # unrolled: XLA fuses the whole march into one loop over the rays
    index = none
    for i, h_t in enumerate(rays.cavity.march(rays.t0, rays.t1, samples)):
      index = step(i, index, h_t)
    return index
  return jax.lax.fori_loop(0, samples, lambda i, index: step(i, index, rays.h_at(rays.sample_depth(i, samples))),
                           none)


def refine_crossing(surface, origins, directions, index, samples: int, refinements: int, near: float = 3.0,
                    far: float = 300.0):
  """The hit between march samples ``index - 1`` and ``index`` by ``refinements`` (>= 1) steps of the Illinois
  variant of false position (exact for a plane).

  Returns ``(t [P], hit [P] bool)``; with unnormalised directions whose camera-frame z is 1, ``t`` is the z-depth.
  """
  rays = _Rays.of(surface, origins, directions, near, far)
  hit = rays.usable & (index > 0) & (index < samples)
  lo = rays.sample_depth(jnp.clip(index - 1, 0, samples - 2), samples)
  hi = rays.sample_depth(jnp.clip(index, 1, samples - 1), samples)

  def false_position(lo, h_lo, hi, h_hi):
    return jnp.clip(lo + (hi - lo) * h_lo / jnp.maximum(h_lo - h_hi, 1e-12), lo, hi)

  def refine(_, state):
    lo, h_lo, hi, h_hi, kept, t, h_t = state
    outside = h_t > 0
    # Illinois: halve the value at an end that survives twice in a row, so that convergence stays superlinear.
    h_hi = jnp.where(outside & (kept < 0), 0.5 * h_hi, h_hi)
    h_lo = jnp.where(~outside & (kept > 0), 0.5 * h_lo, h_lo)
    bracket = (jnp.where(outside, t, lo), jnp.where(outside, h_t, h_lo), jnp.where(outside, hi, t),
               jnp.where(outside, h_hi, h_t))
    t = false_position(*bracket)
    return (*bracket, jnp.where(outside, -1.0, 1.0), t, rays.h_at(t))

  # kept: +1 lo was kept by the last step, -1 hi was, 0 neither yet. A loop whose carried state ends with the
  # step's one evaluation of h: unrolled (or with h computed first), XLA would fuse a copy of every evaluation
  # into each consumer.
  h_lo, h_hi = rays.h_at(lo), rays.h_at(hi)
  t = false_position(lo, h_lo, hi, h_hi)
  state = (lo, h_lo, hi, h_hi, jnp.zeros_like(lo), t, rays.h_at(t))
  state = jax.lax.fori_loop(0, refinements - 1, refine, state)   # the last h evaluated is the answer's
  return jnp.where(hit, state[5], 0.0), hit


def sample_cavity(rng: np.random.Generator, base_range, relief_range, longest_wavelength: float,
                  octaves: int, per_octave: int, tilt_max: float) -> HeightField:
  base = rng.uniform(*base_range)
  relief = noise.sample_octaves(rng, 2, longest_wavelength, octaves, per_octave, rng.uniform(*relief_range))
  return HeightField(base=np.float32(base), tilt=rng.uniform(-tilt_max, tilt_max, 2).astype(np.float32),
                     relief=relief, relief_bound=np.float32(noise.bound(relief)))


def sample_tube(rng: np.random.Generator, radius_range, wobble: float, wobble_wavelength: float,
                relief: float, fold_period_range, fold_depth_range, fold_sharpness: float,
                fold_lobes: float) -> Tube:
  radius = rng.uniform(*radius_range)
  return Tube(
      radius=np.float32(radius),
      centre_x=noise.sample_octaves(rng, 1, wobble_wavelength, 2, 1, wobble),
      centre_y=noise.sample_octaves(rng, 1, wobble_wavelength, 2, 1, wobble),
      relief=noise.sample_octaves(rng, 3, 2.5 * radius, 3, 3, relief),
      fold_period=np.float32(rng.uniform(*fold_period_range)),
      fold_phase=np.float32(rng.uniform(0, 2 * np.pi)),
      fold_depth=np.float32(rng.uniform(*fold_depth_range)),
      fold_sharpness=np.float32(fold_sharpness),
      fold_lobes=np.float32(fold_lobes))


def to_json(surface) -> dict:
  out = {"kind": type(surface).__name__}
  for name, value in surface._asdict().items():
    out[name] = noise.to_json(value) if isinstance(value, noise.FourierBank) else np.asarray(value).tolist()
  return out


def plane(base: float, tilt=(0.0, 0.0)) -> HeightField:
  """The plane z = base + tilt . (x, y) (a height field without relief), for analytic checks."""
  flat = noise.FourierBank(np.zeros((1, 2), np.float32), np.zeros(1, np.float32), np.zeros(1, np.float32))
  return HeightField(np.float32(base), np.asarray(tilt, np.float32), flat, np.float32(0.0))
