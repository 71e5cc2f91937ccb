"""Scene surfaces as implicit functions, and a vectorised ray caster.

Each surface defines ``h(p)`` over world points ``p [..., 3]`` (mm), positive in the free space the camera sits in,
zero on the tissue. The outward unit normal (pointing into the free space, so towards a camera that sees it) is
``grad h / |grad h|``.

- ``HeightField``: the open cavity, ``z = base + tilt . (x, y) + relief(x, y)`` with a multi-octave relief;
  the camera looks along +z from below it.
- ``Tube``: the lumen around a wobbling centreline ``(cx(z), cy(z))``, radius ``radius * (1 + relief) - folds``
  with haustral folds (periodic ridges along z, three lobes around the circumference).

``cast_rays`` samples ``h`` at fixed depths along every ray at once (HeightField: evenly inside the exact bracket
given by the relief bound; Tube: geometrically spaced), takes the first sign change and refines it by false
position (Illinois), so a plane is intersected exactly.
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
  """h(points [..., 3]) -> [...]: > 0 in free space, 0 on the tissue (mm, about the distance to it)."""
  if isinstance(surface, HeightField):
    xy = points[..., :2]
    height = surface.base + xy @ surface.tilt + noise.fourier_noise(surface.relief, xy)
    return height - points[..., 2]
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
  raise ValueError(f"surface: expected HeightField or Tube, got {type(surface).__name__}")


def normals(surface, points):
  """Unit normals [..., 3] at surface points [..., 3], pointing into the free space."""
  if isinstance(surface, HeightField):
    slope = surface.tilt + noise.fourier_noise_grad(surface.relief, points[..., :2])
    grad = jnp.concatenate([slope, -jnp.ones_like(slope[..., :1])], axis=-1)
  else:
    grad = jax.grad(lambda p: jnp.sum(implicit(surface, p)))(points)
  return grad / jnp.linalg.norm(grad, axis=-1, keepdims=True)


def _march_range(surface, origins, directions, near, far):
  """Per-ray range [t0, t1] ([P] each) holding the first hit, whether the ray can hit, and the spacing."""
  if isinstance(surface, HeightField):
    # The tissue lies between the planes base +- (bound + 1 mm): the bracket is exact.
    slope = directions[:, 2] - directions[:, :2] @ surface.tilt
    level = surface.base + origins[:, :2] @ surface.tilt - origins[:, 2]
    usable = slope > 1e-6
    slope = jnp.where(usable, slope, 1.0)
    t0 = jnp.maximum((level - surface.relief_bound - 1.0) / slope, near)
    t1 = jnp.minimum((level + surface.relief_bound + 1.0) / slope, far)
    return t0, t1, usable & (t1 > t0), "linear"
  ones = jnp.ones(origins.shape[0])
  return near * ones, far * ones, ones > 0, "geometric"


def cast_rays(surface, origins, directions, samples: int = 10, refinements: int = 3, near: float = 3.0,
              far: float = 300.0):
  """First intersection of rays ``origins + t * directions`` ([P, 3] each, world) with the surface.

  Returns ``(t [P], hit [P] bool)``; with unnormalised directions whose camera-frame z is 1, ``t`` is the z-depth.
  The first sign change among ``samples`` depths is refined by the Illinois variant of false position (exact for
  a plane).
  """
  def h_at(t):
    return implicit(surface, origins + t[..., None] * directions)

  t0, t1, usable, spacing = _march_range(surface, origins, directions, near, far)

  def march(i, state):
    lo, h_lo, hi, h_hi, found = state
    f = i / (samples - 1)
    t = t0 + f * (t1 - t0) if spacing == "linear" else t0 * (t1 / t0) ** f
    h_t = h_at(t)
    cross = ~found & (h_t <= 0)
    advance = ~found & ~cross
    return (jnp.where(advance, t, lo), jnp.where(advance, h_t, h_lo), jnp.where(cross, t, hi),
            jnp.where(cross, h_t, h_hi), found | cross)

  h0 = h_at(t0)
  start_inside = h0 <= 0       # inside already at t0: no valid first hit
  state = (t0, h0, t0, h0, start_inside)
  if samples > 16:   # long marches compile and run ~10x faster as a loop
    state = jax.lax.fori_loop(1, samples, march, state)
  else:              # a short one fuses best unrolled
    for i in range(1, samples):
      state = march(i, state)
  # Materialise the bracket: XLA would otherwise fuse (recompute) the whole march into each refinement consumer.
  lo, h_lo, hi, h_hi, found = jax.lax.optimization_barrier(state)
  hit = usable & found & ~start_inside

  def refine(_, state):
    lo, h_lo, hi, h_hi, kept = state
    t = jnp.clip(lo + (hi - lo) * h_lo / jnp.maximum(h_lo - h_hi, 1e-12), lo, hi)
    h_t = h_at(t)
    outside = h_t > 0
    # Illinois: halve the value at an end that survives twice in a row, so that convergence stays superlinear.
    h_hi = jnp.where(outside & (kept < 0), 0.5 * h_hi, h_hi)
    h_lo = jnp.where(~outside & (kept > 0), 0.5 * h_lo, h_lo)
    return (jnp.where(outside, t, lo), jnp.where(outside, h_t, h_lo), jnp.where(outside, hi, t),
            jnp.where(outside, h_hi, h_t), jnp.where(outside, -1.0, 1.0))

  # kept: +1 lo was kept by the last step, -1 hi was, 0 neither yet.
  state = (lo, h_lo, hi, h_hi, jnp.zeros_like(lo))
  for i in range(refinements):
    state = jax.lax.optimization_barrier(refine(i, state))
  lo, h_lo, hi, h_hi, _ = state
  t = jnp.clip(lo + (hi - lo) * h_lo / jnp.maximum(h_lo - h_hi, 1e-12), lo, hi)
  return jnp.where(hit, t, 0.0), hit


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
