"""Pinhole camera with a wide field of view and a simple sensor response.

Intrinsics: square pixels, principal point at the image centre. Normalised ``K = [[f, 0, 0.5], [0, f W / H,
0.5], [0, 0, 1]]`` (row 0 divided by W, row 1 by H, the datasets' convention); in pixels ``K_px = diag(W, H, 1)
K``. The default f = 0.6 gives 79.6 deg horizontal, 67.4 deg vertical and 93.7 deg diagonal fields of view at
256x320.

Response, from the linear radiance ``albedo * illumination`` [H, W, 3] to the image in [0, 1]:

  s   = gain * vignetting * radiance,     vignetting = cos(angle to the optical axis)**vignetting_power
  s  += sqrt(shot_noise * max(s, 0) + read_noise**2) * n           (n standard normal per channel: the sum of
                                                                     the shot and read noise, both Gaussian)
  out = clip(s, 0, 1)**(1 / gamma),  then 0 outside the corner mask (radius in half-diagonals; >= 1: none)

and the saved PNG is ``round(255 * out)``.
"""
from typing import NamedTuple

import jax.numpy as jnp
import numpy as np


class Sensor(NamedTuple):
  gain: np.ndarray
  gamma: np.ndarray
  vignetting_power: np.ndarray
  shot_noise: np.ndarray    # variance per unit signal (1 / full well in signal units)
  read_noise: np.ndarray    # standard deviation
  mask_radius: np.ndarray   # fraction of the half diagonal; >= 1 disables the black corner mask


def normalised_intrinsics(focal: float, height: int, width: int) -> np.ndarray:
  """[3, 3] normalised K with square pixels; ``focal`` is fx / W."""
  return np.array([[focal, 0.0, 0.5], [0.0, focal * width / height, 0.5], [0.0, 0.0, 1.0]])


def pixel_intrinsics(normalised_k, height: int, width: int):
  return normalised_k * np.array([[width], [height], [1.0]])


def pixel_rays(k_px, height: int, width: int):
  """Camera-frame ray directions [H, W, 3] with z = 1 through pixel centres (u = column, v = row)."""
  v, u = jnp.meshgrid(jnp.arange(height, dtype=jnp.float32), jnp.arange(width, dtype=jnp.float32),
                      indexing="ij")
  x = (u - k_px[0, 2]) / k_px[0, 0]
  y = (v - k_px[1, 2]) / k_px[1, 1]
  return jnp.stack([x, y, jnp.ones_like(x)], axis=-1)


def vignetting(k_px, height: int, width: int, power):
  """[H, W] cos(angle to the optical axis)**power."""
  rays = pixel_rays(k_px, height, width)
  return (1.0 / jnp.linalg.norm(rays, axis=-1)) ** power


def corner_mask(k_px, height: int, width: int, radius):
  """[H, W] bool, True inside the circular field stop."""
  v, u = jnp.meshgrid(jnp.arange(height, dtype=jnp.float32), jnp.arange(width, dtype=jnp.float32),
                      indexing="ij")
  half_diagonal = 0.5 * np.hypot(height, width)
  return jnp.hypot(u - k_px[0, 2], v - k_px[1, 2]) <= radius * half_diagonal


def response(sensor: Sensor, radiance, k_px, normals=None):
  """Linear radiance [H, W, 3] -> image [H, W, 3] in [0, 1] (before 8-bit quantisation).

  ``normals``: standard normal draws [H, W, 3], or None for a noise-free image.
  """
  height, width = radiance.shape[:2]
  signal = sensor.gain * vignetting(k_px, height, width, sensor.vignetting_power)[..., None] * radiance
  if normals is not None:
    signal = signal + jnp.sqrt(sensor.shot_noise * jnp.maximum(signal, 0.0) + sensor.read_noise ** 2) * normals
  image = jnp.clip(signal, 0.0, 1.0) ** (1.0 / sensor.gamma)
  return jnp.where(corner_mask(k_px, height, width, sensor.mask_radius)[..., None], image, 0.0)


def quantise(image):
  """[0, 1] float -> uint8, round to nearest."""
  return jnp.round(image * 255.0).astype(jnp.uint8)


def to_json(sensor: Sensor) -> dict:
  return {name: float(value) for name, value in sensor._asdict().items()}
