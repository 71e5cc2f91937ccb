"""One frame of the synthetic endoscope: ray cast, albedo, light, sensor; all maps of the frame."""
import functools
from typing import NamedTuple, Optional

import jax
import jax.numpy as jnp
import numpy as np

from delightmono_jax.data.synthetic import camera, geometry, lighting, texture

# Depth samples per ray before refinement: the cavity's bracket is exact, the lumen's spans 3-300 mm
# (geometric steps of 12 %, finer than a haustral fold seen edge-on).
MARCH_SAMPLES = {geometry.HeightField: 10, geometry.Tube: 40}


class Scene(NamedTuple):
  surface: object             # geometry.HeightField or geometry.Tube (world frame, mm)
  texture: texture.Texture
  light: lighting.Light
  sensor: camera.Sensor
  intrinsics: np.ndarray      # [3, 3] normalised K (camera.normalised_intrinsics)


@functools.partial(jax.jit, static_argnames=("height", "width", "spot_model", "samples"))
def _render(scene: Scene, pose, sensor_noise, height: int, width: int, spot_model: str, samples: int):
  k_px = jnp.asarray(scene.intrinsics, jnp.float32) * jnp.array([[width], [height], [1.0]], jnp.float32)
  rays = camera.pixel_rays(k_px, height, width).reshape(-1, 3)
  rotation, origin = pose[:3, :3], pose[:3, 3]
  # Barriers materialise each stage once: XLA would otherwise fuse (recompute) a stage into its several consumers.
  directions = jax.lax.optimization_barrier(rays @ rotation.T)
  origins = jnp.broadcast_to(origin, directions.shape)
  depth, hit = jax.lax.optimization_barrier(geometry.cast_rays(scene.surface, origins, directions, samples=samples))
  points_world = origins + depth[:, None] * directions
  normals = jax.lax.optimization_barrier(geometry.normals(scene.surface, points_world) @ rotation)
  points = depth[:, None] * rays
  albedo = jax.lax.optimization_barrier(texture.albedo(scene.texture, points_world))
  shading, specular = jax.lax.optimization_barrier(lighting.shade(scene.light, points, normals, spot_model))
  valid = hit[:, None]
  normals = jnp.where(valid, normals, 0.0)
  albedo = jnp.where(valid, albedo, 0.0)
  shading = jnp.where(hit, shading, 0.0)
  specular = jnp.where(hit, specular, 0.0)
  illumination = shading + specular
  radiance = albedo * illumination[:, None]
  shape = (height, width)
  image = camera.response(scene.sensor, radiance.reshape(*shape, 3), k_px, sensor_noise)
  return {"rgb": camera.quantise(image), "image": image, "depth": depth.reshape(shape),
          "valid": hit.reshape(shape), "normals": normals.reshape(*shape, 3), "albedo": albedo.reshape(*shape, 3),
          "shading": shading.reshape(shape), "specular": specular.reshape(shape),
          "illumination": illumination.reshape(shape), "radiance": radiance.reshape(*shape, 3)}


def render_frame(scene: Scene, pose, height: int, width: int, rng: Optional[np.random.Generator] = None,
                 spot_model: str = "power") -> dict:
  """Renders one frame from camera-to-world ``pose [4, 4]`` (x right, y down, z forward; mm).

  ``rng``: draws the sensor noise (None: noise-free; numpy's normals are 3x faster than jax.random on CPU). Returns numpy arrays: rgb uint8 [H, W, 3]; image float32 [H, W, 3]
  (the response before quantisation); depth float32 [H, W] z-depth in mm, 0 where invalid; valid bool [H, W];
  normals [H, W, 3] unit, camera frame, towards the camera; albedo [H, W, 3] linear; shading, specular,
  illumination [H, W]; radiance [H, W, 3] = albedo * illumination.
  """
  if type(scene.surface) not in MARCH_SAMPLES:
    raise ValueError(f"scene.surface: expected HeightField or Tube, got {type(scene.surface).__name__}")
  if spot_model not in lighting.SPOT_MODELS:
    raise ValueError(f"spot_model: expected one of {lighting.SPOT_MODELS}, got {spot_model!r}")
  sensor_noise = None if rng is None else rng.standard_normal((2, height, width, 3), dtype=np.float32)
  out = _render(scene, jnp.asarray(pose, jnp.float32), sensor_noise, height=int(height), width=int(width),
                spot_model=spot_model, samples=MARCH_SAMPLES[type(scene.surface)])
  return {name: np.asarray(value) for name, value in out.items()}
