"""Smooth scope motion: camera-to-world poses [N, 4, 4] (right-handed; camera x right, y down, z forward; mm).

Every degree of freedom is a sum of slow sinusoids of a warped time ``s``: the warp slows the motion to 3 % of
its speed during ``static_stretches`` stretches covering ``static_fraction`` of the frames (near-static scope).
"""
import numpy as np

from delightmono_jax.data.synthetic import geometry


def rotation(yaw, pitch, roll):
  """R = Ry(yaw) Rx(pitch) Rz(roll) for arrays [N] (rad) -> [N, 3, 3]."""
  cy, sy, cp, sp, cr, sr = np.cos(yaw), np.sin(yaw), np.cos(pitch), np.sin(pitch), np.cos(roll), np.sin(roll)
  one, zero = np.ones_like(yaw), np.zeros_like(yaw)
  ry = np.stack([np.stack([cy, zero, sy], -1), np.stack([zero, one, zero], -1), np.stack([-sy, zero, cy], -1)], -2)
  rx = np.stack([np.stack([one, zero, zero], -1), np.stack([zero, cp, -sp], -1), np.stack([zero, sp, cp], -1)], -2)
  rz = np.stack([np.stack([cr, -sr, zero], -1), np.stack([sr, cr, zero], -1), np.stack([zero, zero, one], -1)], -2)
  return ry @ rx @ rz


def warped_time(rng: np.random.Generator, frames: int, fps: float, static_stretches: int,
                static_fraction: float) -> np.ndarray:
  """[N] seconds of motion elapsed at each frame, near-constant inside the static stretches."""
  speed = np.ones(frames)
  length = int(round(static_fraction * frames / max(static_stretches, 1)))
  for _ in range(static_stretches if length >= 2 else 0):
    start = rng.integers(0, max(frames - length, 1))
    window = np.zeros(frames)
    window[start:start + length] = 1.0
    ramp = np.hanning(5) / np.hanning(5).sum()
    speed -= 0.97 * np.clip(np.convolve(window, ramp, mode="same"), 0, 1)
  speed = np.clip(speed, 0.03, 1.0)
  return np.concatenate([[0.0], np.cumsum(speed[1:])]) / fps


def _wave(rng, s, amplitude, period_range):
  return amplitude * np.sin(2 * np.pi * s / rng.uniform(*period_range) + rng.uniform(0, 2 * np.pi))


def _poses(rotations, positions):
  poses = np.tile(np.eye(4), (len(positions), 1, 1))
  poses[:, :3, :3] = rotations
  poses[:, :3, 3] = positions
  return poses


def cavity_trajectory(rng: np.random.Generator, surface: geometry.HeightField, s: np.ndarray, speed: float,
                      advance: float, rotation_amplitude_deg: float, view_tilt_deg: float,
                      clearance: float, backoff: float) -> np.ndarray:
  """Lateral sweep with forward/backward motion below the tissue, never closer than ``clearance`` mm (plus a
  random ``backoff`` in [0, backoff]), viewing it obliquely (up to ``view_tilt_deg`` from the vertical)."""
  heading = rng.uniform(0, 2 * np.pi)
  x = speed * s * np.cos(heading) + _wave(rng, s, 0.3 * speed, (2, 5))
  y = speed * s * np.sin(heading) + _wave(rng, s, 0.3 * speed, (2, 5))
  x, y = x - x.mean(), y - y.mean()
  forward = _wave(rng, s, advance, (2.5, 6))
  lowest = surface.base + surface.tilt[0] * x + surface.tilt[1] * y - surface.relief_bound
  z = forward + (lowest - forward).min() - clearance - rng.uniform(0, backoff)
  amp = np.deg2rad(rotation_amplitude_deg)
  tilt, azimuth = np.deg2rad(view_tilt_deg) * np.sqrt(rng.uniform(0.2, 1.0)), rng.uniform(0, 2 * np.pi)
  yaw = tilt * np.cos(azimuth) + _wave(rng, s, amp, (3, 8))
  pitch = tilt * np.sin(azimuth) + _wave(rng, s, amp, (3, 8))
  roll = rng.uniform(-np.pi, np.pi) + _wave(rng, s, amp, (4, 10))
  return _poses(rotation(yaw, pitch, roll), np.stack([x, y, z], -1))


def tube_trajectory(rng: np.random.Generator, surface: geometry.Tube, s: np.ndarray, speed: float,
                    advance: float, rotation_amplitude_deg: float, view_tilt_deg: float,
                    max_offset: float) -> np.ndarray:
  """Advance along the lumen with back-and-forth motion, looking along its centreline (plus wobble)."""
  z = speed * s + _wave(rng, s, advance, (2.5, 6))
  centre = np.asarray(geometry.centreline(surface, z), np.float64)
  slope = np.gradient(centre, z, axis=0) if len(z) > 1 and np.ptp(z) > 0 else np.zeros_like(centre)
  offset = max_offset * float(surface.radius) * np.stack(
      [np.sin(2 * np.pi * s / rng.uniform(3, 8) + rng.uniform(0, 2 * np.pi)),
       np.sin(2 * np.pi * s / rng.uniform(3, 8) + rng.uniform(0, 2 * np.pi))], -1) / np.sqrt(2)
  amp, tilt = np.deg2rad(rotation_amplitude_deg), np.deg2rad(view_tilt_deg)
  yaw = np.arctan(slope[:, 0]) + rng.uniform(-tilt, tilt) + _wave(rng, s, amp, (3, 8))
  pitch = -np.arcsin(slope[:, 1] / np.sqrt(1 + (slope ** 2).sum(-1))) + rng.uniform(-tilt, tilt) + _wave(
      rng, s, amp, (3, 8))
  roll = rng.uniform(-np.pi, np.pi) + _wave(rng, s, 2 * amp, (4, 10))
  return _poses(rotation(yaw, pitch, roll), np.concatenate([centre + offset, z[:, None]], -1))
