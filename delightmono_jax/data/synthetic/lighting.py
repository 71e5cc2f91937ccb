"""The scope's light: a spotlight attached to the camera, inverse-square falloff, Lambert plus specular.

All in the camera frame (mm). For a surface point p with unit normal n (towards the camera), light position l,
``d = |p - l|``, ``w = (p - l) / d``:

  spot     = max(w . a, 0)**mu                      (model "power")  or  exp(-mu (1 - w . a))  (model "exp")
  falloff  = (reference_distance / d)**2
  shading  = intensity * max(n . -w, 0) * spot * falloff                          (diffuse)
  specular = intensity * specular * max(n . h, 0)**shininess * spot * falloff     (Blinn-Phong, h the half vector
             between -w and the direction to the camera), only where n . -w > 0
  illumination = shading + specular

The image is ``albedo * illumination`` in linear space (the Retinex model the paper assumes, so the saved maps
compose it exactly); the specular lobe is strong enough to saturate the sensor, which turns highlights white.
"""
from typing import NamedTuple

import jax.numpy as jnp
import numpy as np

SPOT_MODELS = ("power", "exp")


class Light(NamedTuple):
  offset: np.ndarray              # [3] light position in the camera frame, mm
  direction: np.ndarray           # [3] unit principal direction in the camera frame (near +z)
  mu: np.ndarray                  # [] spotlight spread exponent, 0 = isotropic
  intensity: np.ndarray           # [] shading of a frontal point at reference_distance on the axis
  reference_distance: np.ndarray  # [] mm
  specular: np.ndarray            # [] specular weight (0 = off)
  shininess: np.ndarray           # [] Blinn-Phong exponent


def spot(cosine, mu, model: str):
  if model == "power":
    return jnp.maximum(cosine, 0.0) ** mu
  if model == "exp":
    return jnp.exp(-mu * (1.0 - cosine))
  raise ValueError(f"spot model: expected one of {SPOT_MODELS}, got {model!r}")


def shade(light: Light, points, normals, model: str = "power"):
  """points, normals [..., 3] camera frame -> (shading [...], specular [...])."""
  to_point = points - light.offset
  distance = jnp.linalg.norm(to_point, axis=-1, keepdims=True)
  w = to_point / distance
  strength = (light.intensity * spot(jnp.sum(w * light.direction, -1), light.mu, model)
              * (light.reference_distance / distance[..., 0]) ** 2)
  lambert = jnp.sum(normals * -w, -1)
  shading = strength * jnp.maximum(lambert, 0.0)
  view = -points / jnp.linalg.norm(points, axis=-1, keepdims=True)
  half = view - w
  half = half / jnp.linalg.norm(half, axis=-1, keepdims=True)
  lobe = jnp.maximum(jnp.sum(normals * half, -1), 0.0) ** light.shininess
  specular = jnp.where(lambert > 0, strength * light.specular * lobe, 0.0)
  return shading, specular


def sample_light(rng: np.random.Generator, offset_range, tilt_max_deg: float, mu_range, intensity_range,
                 reference_distance: float, specular: float, shininess_range) -> Light:
  radius = rng.uniform(*offset_range)
  angle = rng.uniform(0, 2 * np.pi)
  tilt = np.deg2rad(rng.uniform(0, tilt_max_deg))
  azimuth = rng.uniform(0, 2 * np.pi)
  direction = np.array([np.sin(tilt) * np.cos(azimuth), np.sin(tilt) * np.sin(azimuth), np.cos(tilt)])
  return Light(offset=np.array([radius * np.cos(angle), radius * np.sin(angle), 0.0], np.float32),
               direction=direction.astype(np.float32), mu=np.float32(rng.uniform(*mu_range)),
               intensity=np.float32(rng.uniform(*intensity_range)),
               reference_distance=np.float32(reference_distance), specular=np.float32(specular),
               shininess=np.float32(rng.uniform(*shininess_range)))


def to_json(light: Light) -> dict:
  return {name: np.asarray(value).tolist() for name, value in light._asdict().items()}
