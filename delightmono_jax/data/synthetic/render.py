"""One frame of the synthetic endoscope: ray cast, albedo, light, sensor; all maps of the frame."""
import functools
from typing import NamedTuple, Optional

import jax
import jax.numpy as jnp
import numpy as np

from delightmono_jax.data.synthetic import camera, geometry, lighting, texture

# (depth samples per ray, false-position refinements): the cavity's bracket is exact, the lumen's spans 3-300 mm
# (geometric steps of 12 %, finer than a haustral fold seen edge-on). After eight refinements 99.99 % of the
# pixels are within 0.013 mm (cavity) or 0.22 mm (lumen) of a 20-step solution; three left 1 % of them 0.09-0.26
# mm off.
MARCH = {geometry.HeightField: (10, 8), geometry.Tube: (40, 8)}


class Scene(NamedTuple):
  surface: object             # geometry.HeightField or geometry.Tube (world frame, mm)
  texture: texture.Texture
  light: lighting.Light
  sensor: camera.Sensor
  intrinsics: np.ndarray      # [3, 3] normalised K (camera.normalised_intrinsics)


# The render is four jitted stages, so that what each computes is materialised once: XLA:CPU drops optimization
# barriers, and inside one computation it fuses a copy of every (cheap-looking, polynomial) noise sum into each of
# its consumers, and into each colour channel of a [P, 3] output.
def _camera_rays(intrinsics, pose, height: int, width: int):
  """(camera-frame rays with z = 1 [P, 3], world directions [P, 3], world origins [P, 3], K in pixels)."""
  k_px = jnp.asarray(intrinsics, jnp.float32) * jnp.array([[width], [height], [1.0]], jnp.float32)
  rays = camera.pixel_rays(k_px, height, width).reshape(-1, 3)
  directions = rays @ pose[:3, :3].T
  return rays, directions, jnp.broadcast_to(pose[:3, 3], directions.shape), k_px


@functools.partial(jax.jit, static_argnames=("height", "width", "samples"))
def _march(surface, intrinsics, pose, height: int, width: int, samples: int):
  _, directions, origins, _ = _camera_rays(intrinsics, pose, height, width)
  return geometry.first_crossing(surface, origins, directions, samples)


@functools.partial(jax.jit, static_argnames=("height", "width", "samples", "refinements"))
def _refine(surface, intrinsics, pose, index, height: int, width: int, samples: int, refinements: int):
  _, directions, origins, _ = _camera_rays(intrinsics, pose, height, width)
  return geometry.refine_crossing(surface, origins, directions, index, samples, refinements)


@functools.partial(jax.jit, static_argnames=("height", "width"))
def _surface_fields(surface, tissue, intrinsics, pose, depth, height: int, width: int):
  """The scalar fields at the hit points, [7, P]: grad h (3), texture (4); each element evaluates its own field."""
  _, directions, origins, _ = _camera_rays(intrinsics, pose, height, width)
  points_world = origins + depth[:, None] * directions
  return jnp.stack(geometry.gradient(surface, points_world) + texture.fields(tissue, points_world))


@functools.partial(jax.jit, static_argnames=("height", "width", "spot_model"))
def _shade_and_expose(scene: Scene, pose, depth, hit, fields, sensor_noise, height: int, width: int,
                      spot_model: str):
  rays, _, _, k_px = _camera_rays(scene.intrinsics, pose, height, width)
  grad = fields[:3].T
  normals = (grad / jnp.linalg.norm(grad, axis=-1, keepdims=True)) @ pose[:3, :3]
  albedo = texture.colour(scene.texture, *fields[3:])
  shading, specular = lighting.shade(scene.light, depth[:, None] * rays, normals, spot_model)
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


def _render(scene: Scene, pose, sensor_noise, height: int, width: int, spot_model: str, march: tuple):
  index = _march(scene.surface, scene.intrinsics, pose, height, width, march[0])
  depth, hit = _refine(scene.surface, scene.intrinsics, pose, index, height, width, *march)
  fields = _surface_fields(scene.surface, scene.texture, scene.intrinsics, pose, depth, height, width)
  return _shade_and_expose(scene, pose, depth, hit, fields, sensor_noise, height, width, spot_model)


def render_frame(scene: Scene, pose, height: int, width: int, rng: Optional[np.random.Generator] = None,
                 spot_model: str = "power") -> dict:
  """Renders one frame from camera-to-world ``pose [4, 4]`` (x right, y down, z forward; mm).

  ``rng``: draws the sensor noise (None: noise-free; numpy's normals are 3x faster than jax.random on CPU).
  Returns numpy arrays: rgb uint8 [H, W, 3]; image float32 [H, W, 3] (the response before quantisation);
  depth float32 [H, W] z-depth in mm, 0 where invalid; valid bool [H, W];
  normals [H, W, 3] unit, camera frame, towards the camera; albedo [H, W, 3] linear; shading, specular,
  illumination [H, W]; radiance [H, W, 3] = albedo * illumination.
  """
  if type(scene.surface) not in MARCH:
    raise ValueError(f"scene.surface: expected HeightField or Tube, got {type(scene.surface).__name__}")
  if spot_model not in lighting.SPOT_MODELS:
    raise ValueError(f"spot_model: expected one of {lighting.SPOT_MODELS}, got {spot_model!r}")
  sensor_noise = None if rng is None else rng.standard_normal((height, width, 3), dtype=np.float32)
  out = _render(scene, jnp.asarray(pose, jnp.float32), sensor_noise, height=int(height), width=int(width),
                spot_model=spot_model, march=MARCH[type(scene.surface)])
  return {name: np.asarray(value) for name, value in out.items()}
