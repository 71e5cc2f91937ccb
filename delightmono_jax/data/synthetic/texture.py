"""Tissue albedo as a solid texture over world points, so it is fixed to the surface in every frame.

Linear RGB albedo in (0, 1): a reddish base colour that varies smoothly, two vessel networks (large dark vessels
and finer capillaries, drawn where a smooth noise field crosses zero), a fine grain, and low-texture patches
where all of it fades to a flat colour.
"""
from typing import NamedTuple

import jax.numpy as jnp
import numpy as np

from delightmono_jax.data.synthetic import noise


class Texture(NamedTuple):
  tissue: np.ndarray              # [2, 3] linear RGB of the two base tones
  vessel_colour: np.ndarray       # [3]
  patch_colour: np.ndarray        # [3] colour of the low-texture patches
  variation: noise.FourierBank    # base tone mix, about in [-1, 1]
  vessels: noise.FourierBank      # large vessels at its zero set
  capillaries: noise.FourierBank  # fine vessels at its zero set
  grain: noise.FourierBank        # small multiplicative grain
  patches: noise.FourierBank      # low-texture patches where > patch_threshold
  vessel_width: np.ndarray        # [] noise units of the large vessels' half width
  capillary_width: np.ndarray     # []
  patch_threshold: np.ndarray     # []


def fields(texture: Texture, points):
  """points [..., 3] world (mm) -> the texture's four scalar fields [...]: tone mix, vessel, grain, flat patch."""
  mix = 0.5 + 0.5 * jnp.tanh(2.0 * noise.fourier_noise(texture.variation, points))
  vessel = jnp.maximum(jnp.exp(-(noise.fourier_noise(texture.vessels, points) / texture.vessel_width) ** 2),
                       0.6 * jnp.exp(-(noise.fourier_noise(texture.capillaries, points)
                                       / texture.capillary_width) ** 2))
  grain = 1 + noise.fourier_noise(texture.grain, points)
  flat = jnp.clip((noise.fourier_noise(texture.patches, points) - texture.patch_threshold) * 4, 0, 1)
  return [mix, vessel, grain, flat]


def colour(texture: Texture, mix, vessel, grain, flat):
  """The four fields [...] -> linear RGB albedo [..., 3]."""
  mix, vessel, grain, flat = (f[..., None] for f in (mix, vessel, grain, flat))
  rgb = texture.tissue[0] * (1 - mix) + texture.tissue[1] * mix
  rgb = rgb * (1 - vessel) + texture.vessel_colour * vessel
  rgb = rgb * grain
  rgb = rgb * (1 - flat) + texture.patch_colour * flat
  return jnp.clip(rgb, 0.02, 0.98)


def sample_texture(rng: np.random.Generator, scale: float = 1.0) -> Texture:
  """A random tissue texture; ``scale`` multiplies every wavelength (1: laparoscopy, mm)."""
  tone = rng.uniform(0.85, 1.1)
  tissue = np.array([[0.70, 0.17, 0.13], [0.86, 0.34, 0.27]]) * tone * rng.uniform(0.9, 1.1, (2, 3))
  return Texture(
      tissue=tissue.astype(np.float32),
      vessel_colour=(np.array([0.40, 0.06, 0.08]) * rng.uniform(0.8, 1.2, 3)).astype(np.float32),
      patch_colour=(np.array([0.80, 0.30, 0.24]) * rng.uniform(0.9, 1.1, 3)).astype(np.float32),
      variation=noise.sample_octaves(rng, 3, 60.0 * scale, 2, 2, 1.0),
      vessels=noise.sample_octaves(rng, 3, 40.0 * scale, 2, 3, 1.0),
      capillaries=noise.sample_octaves(rng, 3, 10.0 * scale, 2, 2, 1.0),
      grain=noise.sample_octaves(rng, 3, 3.0 * scale, 1, 2, 0.06),
      patches=noise.sample_octaves(rng, 3, 80.0 * scale, 1, 2, 1.0),
      vessel_width=np.float32(rng.uniform(0.025, 0.04)),
      capillary_width=np.float32(rng.uniform(0.02, 0.03)),
      patch_threshold=np.float32(rng.uniform(0.2, 0.45)))
