"""One random sequence of a preset: its scene (surface, texture, light, sensor, K) and its camera poses."""
import numpy as np

from delightmono_jax.data.synthetic import camera, geometry, lighting, texture, trajectory
from delightmono_jax.data.synthetic.presets import Preset
from delightmono_jax.data.synthetic.render import Scene


def sample_sequence(preset: Preset, seed: int, index: int):
  """-> (Scene, poses float64 [frames, 4, 4] camera-to-world). Depends only on (preset, seed, index)."""
  rng = np.random.default_rng([seed, index])
  p = preset
  if p.geometry == "cavity":
    surface = geometry.sample_cavity(rng, p.base_range, p.relief_range, p.relief_wavelength, p.relief_octaves,
                                     p.relief_per_octave, p.tilt_max)
  else:
    surface = geometry.sample_tube(rng, p.radius_range, p.wobble, p.wobble_wavelength, p.tube_relief,
                                   p.fold_period_range, p.fold_depth_range, p.fold_sharpness, p.fold_lobes)
  tissue = texture.sample_texture(rng, p.texture_scale)
  light = lighting.sample_light(rng, p.light_offset_range, p.light_tilt_max_deg, p.mu_range, p.intensity_range,
                                p.reference_distance, p.specular, p.shininess_range)
  sensor = camera.Sensor(*(np.float32(getattr(p, name)) for name in camera.Sensor._fields))
  s = trajectory.warped_time(rng, p.frames, p.fps, p.static_stretches, p.static_fraction)
  if p.geometry == "cavity":
    poses = trajectory.cavity_trajectory(rng, surface, s, p.speed, p.advance, p.rotation_amplitude_deg,
                                         p.view_tilt_deg, p.clearance, p.backoff)
  else:
    poses = trajectory.tube_trajectory(rng, surface, s, p.speed, p.advance, p.rotation_amplitude_deg,
                                       p.view_tilt_deg, p.max_offset)
  scene = Scene(surface, tissue, light, sensor, camera.normalised_intrinsics(p.focal, p.height, p.width))
  return scene, poses


def noise_rng(preset: Preset, seed: int, index: int, frame: int):
  """The sensor-noise generator of one frame, or None when the preset is noise-free."""
  if preset.shot_noise == 0 and preset.read_noise == 0:
    return None
  return np.random.default_rng([seed, index, frame, 1])
