"""Named settings of the synthetic endoscope: every physical parameter, all overridable."""
import dataclasses


@dataclasses.dataclass(frozen=True)
class Preset:
  name: str
  geometry: str                   # "cavity" (height field) or "tube" (lumen)
  sequences: int = 12
  frames: int = 50
  height: int = 256
  width: int = 320
  fps: float = 15.0
  focal: float = 0.6              # fx / W; square pixels (camera.py)
  # cavity (mm)
  base_range: tuple = (70.0, 95.0)
  relief_range: tuple = (20.0, 32.0)
  relief_wavelength: float = 120.0
  relief_octaves: int = 3
  relief_per_octave: int = 3
  tilt_max: float = 0.15
  clearance: float = 25.0          # closest the camera gets to the tissue's lower bound
  backoff: float = 35.0            # random extra distance, up to
  # tube (mm; relief and folds as fractions of the radius)
  radius_range: tuple = (18.0, 24.0)
  wobble: float = 10.0
  wobble_wavelength: float = 220.0
  tube_relief: float = 0.05
  fold_period_range: tuple = (22.0, 34.0)
  fold_depth_range: tuple = (0.2, 0.35)
  fold_sharpness: float = 4.0
  fold_lobes: float = 0.6
  max_offset: float = 0.2
  # texture
  texture_scale: float = 1.0
  # light (camera frame)
  light_offset_range: tuple = (2.0, 6.0)
  light_tilt_max_deg: float = 12.0
  mu_range: tuple = (0.0, 3.0)
  spot_model: str = "power"
  intensity_range: tuple = (0.6, 1.0)
  reference_distance: float = 40.0
  specular: float = 3.0
  shininess_range: tuple = (40.0, 120.0)
  # sensor
  gain: float = 2.5
  gamma: float = 2.2
  vignetting_power: float = 2.0
  shot_noise: float = 1.0 / 1500.0
  read_noise: float = 0.004
  mask_radius: float = 2.0        # >= 1: no corner mask
  # motion
  speed: float = 12.0             # mm/s (lateral sweep in the cavity, advance in the lumen)
  advance: float = 8.0            # mm amplitude of the forward/backward motion
  rotation_amplitude_deg: float = 5.0
  view_tilt_deg: float = 35.0
  static_stretches: int = 1
  static_fraction: float = 0.2


PRESETS = {
    "laparoscopy": Preset(name="laparoscopy", geometry="cavity"),
    "colon": Preset(name="colon", geometry="tube", sequences=8, frames=40, fps=12.0, focal=0.45,
                    light_offset_range=(1.5, 4.0), reference_distance=25.0, speed=15.0, advance=10.0,
                    view_tilt_deg=8.0, mask_radius=0.95, texture_scale=0.6, vignetting_power=3.0, gain=1.5),
    "tiny": Preset(name="tiny", geometry="cavity", sequences=3, frames=6, height=64, width=80,
                   static_stretches=0),
}


def get_preset(name: str, **overrides) -> Preset:
  """The named preset with ``overrides`` (any Preset field) applied."""
  if name not in PRESETS:
    raise ValueError(f"preset: expected one of {sorted(PRESETS)}, got {name!r}")
  fields = {f.name for f in dataclasses.fields(Preset)} - {"name"}
  unknown = sorted(set(overrides) - fields)
  if unknown:
    raise ValueError(f"preset overrides: unknown field(s) {unknown}; expected some of {sorted(fields)}")
  preset = dataclasses.replace(PRESETS[name], **overrides)
  if preset.geometry not in ("cavity", "tube"):
    raise ValueError(f"preset geometry: expected 'cavity' or 'tube', got {preset.geometry!r}")
  for key in ("sequences", "frames", "height", "width"):
    if int(getattr(preset, key)) < 1:
      raise ValueError(f"preset {key}: expected a positive integer, got {getattr(preset, key)!r}")
  return preset
