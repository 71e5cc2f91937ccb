"""The enhancement baselines (CLAHE, LIME) against their defining properties, and ``data.enhance`` applied the same
way in the datasets and the predictors."""
import dataclasses

import cv2
import jax
import numpy as np
import pytest

from delightmono_jax import config, models
from delightmono_jax.data import build_dataset, enhance
from delightmono_jax.eval import inference
from delightmono_jax.ops.clahe import clahe
from delightmono_jax.ops.lime import initial_illumination, lime, refine_illumination, smoothing_weights
from tests.data_trees import make_synthetic


def textured(height=48, width=64, seed=0, low=0.3, high=1.0) -> np.ndarray:
  """A smooth colour pattern with a few edges, in [low, high]."""
  rng = np.random.default_rng(seed)
  y, x = np.mgrid[0:height, 0:width] / max(height, width)
  base = np.stack([np.sin(6 * x + c) * np.cos(4 * y - c) for c in (0.0, 1.0, 2.0)], -1)
  base = (base + 1) / 2 + 0.3 * (x[..., None] > 0.5) + 0.02 * rng.standard_normal((height, width, 3))
  base = (base - base.min()) / (base.max() - base.min())
  return (low + (high - low) * base).astype(np.float32)


def lab(image_u8):
  return cv2.cvtColor(image_u8, cv2.COLOR_RGB2LAB).astype(np.int32)


# --- CLAHE ------------------------------------------------------------------------------------------------------
def test_clahe_changes_lightness_only_and_spreads_a_narrow_histogram():
  flat = np.round(textured(low=0.35, high=0.5) * 255).astype(np.uint8)
  out = clahe(flat, clip_limit=2.0, tiles=4)
  before, after = lab(flat), lab(out)
  assert np.abs(after[..., 1:] - before[..., 1:]).max() <= 3      # a, b kept (8-bit round trips)
  assert after[..., 0].std() > 1.5 * before[..., 0].std()
  stronger = lab(clahe(flat, clip_limit=8.0, tiles=4))
  assert stronger[..., 0].std() > after[..., 0].std()              # the clip limit bounds the contrast gain


def test_clahe_refuses_what_is_not_an_8bit_rgb_image():
  with pytest.raises(ValueError, match="uint8 RGB"):
    clahe(np.zeros((8, 8, 3), np.float32))
  with pytest.raises(ValueError, match="clip_limit"):
    clahe(np.zeros((8, 8, 3), np.uint8), clip_limit=0.0)


# --- LIME -------------------------------------------------------------------------------------------------------
def test_lime_initial_illumination_is_the_brightest_channel_so_nothing_saturates():
  image = textured(low=0.05, high=0.4)
  t0 = initial_illumination(image)
  np.testing.assert_array_equal(t0, image.max(-1))
  enhanced, t = lime(image, alpha=0.0, gamma=1.0)         # no refinement, no gamma: I / T0
  np.testing.assert_allclose(t, t0, rtol=1e-6)
  np.testing.assert_allclose(enhanced.max(-1), 1.0, atol=1e-6)
  assert enhanced.max() <= 1.0


def test_lime_refinement_minimises_its_objective():
  t0 = initial_illumination(textured(height=12, width=14, low=0.1, high=0.9))
  alpha, sigma, eps = 0.15, 2.0, 1e-3
  wx, wy = smoothing_weights(t0, sigma, eps)

  def objective(t):    # the quadratic problem written out with np.diff (forward differences, none past the border)
    return (np.sum((t - t0) ** 2) + alpha * np.sum(wx[:, :-1] * np.diff(t, axis=1) ** 2)
            + alpha * np.sum(wy[:-1, :] * np.diff(t, axis=0) ** 2))

  t = refine_illumination(t0, alpha, sigma, eps)
  best = objective(t)
  rng = np.random.default_rng(0)
  for _ in range(20):
    assert objective(t + 1e-3 * rng.standard_normal(t.shape)) > best
  assert best < objective(t0)
  np.testing.assert_allclose(refine_illumination(np.full((9, 11), 0.37)), 0.37, rtol=1e-9)


def test_lime_refinement_is_structure_aware():
  """Noise in flat regions is smoothed away, a strong edge is kept."""
  rng = np.random.default_rng(1)
  t0 = np.where(np.arange(40)[None, :] < 20, 0.2, 0.8) * np.ones((30, 1)) + 0.02 * rng.standard_normal((30, 40))
  t = refine_illumination(t0, alpha=0.15)
  assert t[:, 2:16].std() < 0.5 * t0[:, 2:16].std()
  assert t[:, 24:38].std() < 0.5 * t0[:, 24:38].std()
  assert np.mean(t[:, 21] - t[:, 18]) > 0.75 * 0.6   # three quarters of the 0.6 step survive


def test_lime_leaves_a_fully_lit_image_unchanged_and_brightens_a_darkened_one_back():
  lit = textured()
  lit = lit / lit.max(-1, keepdims=True)            # the brightest channel 1 everywhere: T = 1
  np.testing.assert_allclose(lime(lit)[0], lit, atol=1e-5)
  image = textured(low=0.5, high=1.0)
  dark = 0.25 * image
  brightened = lime(dark)[0]
  assert np.abs(brightened - image).mean() < 0.5 * np.abs(dark - image).mean()


# --- data.enhance -----------------------------------------------------------------------------------------------
def data_config(method, **fields):
  return dataclasses.replace(config.DataConfig(), enhance=method, **fields)


def test_enhancer_from_config_applies_the_method_per_frame_on_any_batch_shape():
  assert enhance.from_config(data_config("none")) is None
  frames = np.round(np.stack([textured(seed=s, low=0.1, high=0.5) for s in range(6)]) * 255).astype(np.uint8)
  frames = frames.reshape(2, 3, *frames.shape[1:])
  enhancer = enhance.from_config(data_config("clahe", clahe_clip_limit=3.0, clahe_tiles=4))
  out = enhancer(frames)
  assert out.shape == frames.shape and out.dtype == np.uint8
  np.testing.assert_array_equal(out[1, 2], clahe(frames[1, 2], 3.0, 4))
  np.testing.assert_array_equal(enhancer(frames / 255.0), out)      # floats in [0, 1] are quantised first
  lime_out = enhance.from_config(data_config("lime"))(frames[0, :1])
  expected = np.round(lime(frames[0, 0] / 255.0)[0] * 255).astype(np.uint8)
  assert np.abs(lime_out[0].astype(int) - expected).max() <= 1
  with pytest.raises(ValueError, match="sci_weights"):
    enhance.from_config(data_config("sci"))


def test_dataset_enhances_each_frame_once_before_augmentation(tmp_path):
  root = make_synthetic(str(tmp_path / "data"), frames=6)
  calls = []
  base = enhance.from_config(data_config("clahe"))

  def counting(frames):
    calls.append(len(frames))
    return base(frames)

  plain = build_dataset("synthetic", root, "train", 32, 40)
  enhanced = build_dataset("synthetic", root, "train", 32, 40).enhance_with(
      enhance.Enhancer("clahe", counting, {}))
  for i in range(len(plain)):
    item, raw = enhanced.sample(i, uint8=True), plain.sample(i, uint8=True)
    np.testing.assert_array_equal(item["images"], base(raw["images"]))
    np.testing.assert_array_equal(item["images_aug"], item["images"])
  unique_frames = len({(s.sequence, s.frame + o) for s in plain.samples for o in plain.frame_offsets})
  assert sum(calls) == unique_frames
  flipped = build_dataset("synthetic", root, "train", 32, 40, augment=True).enhance_with(base)
  for seed in range(8):   # a flip (drawn for some seeds) mirrors the enhanced frames
    item = flipped.sample(0, np.random.default_rng(seed), uint8=True)
    raw = base(plain.sample(0, uint8=True)["images"])
    assert np.array_equal(item["images"], raw) or np.array_equal(item["images"], raw[:, :, ::-1])


def test_predictors_enhance_their_input_as_the_config_says():
  cfg = dataclasses.replace(config.Config(), data=dataclasses.replace(config.Config().data, height=64, width=64))
  variables = models.init_variables(models.build_networks(cfg.model), jax.random.key(0), 64, 64)
  images = np.round(np.stack([textured(64, 64, seed=s, low=0.05, high=0.4) for s in range(2)]) * 255).astype(np.uint8)
  with_clahe = dataclasses.replace(cfg, data=dataclasses.replace(cfg.data, enhance="clahe"))
  enhanced = enhance.from_config(with_clahe.data)(images)
  plain = inference.make_predictor(cfg, variables, outputs=("depth",))
  np.testing.assert_allclose(inference.make_predictor(with_clahe, variables, outputs=("depth",))(images)["disp"],
                             plain(enhanced)["disp"], rtol=1e-6)
  pairs = np.concatenate([images, images[::-1]], axis=-1)
  np.testing.assert_allclose(inference.make_pose_predictor(with_clahe, variables)(pairs),
                             inference.make_pose_predictor(cfg, variables)(
                                 np.concatenate([enhanced, enhanced[::-1]], axis=-1)), rtol=1e-5, atol=1e-7)
