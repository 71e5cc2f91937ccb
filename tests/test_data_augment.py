import colorsys

import numpy as np

from delightmono_jax.data import augment


def test_hue_shift_against_colorsys():
  rgb = np.random.default_rng(1).random((4, 5, 3)).astype(np.float32)
  out = augment.adjust_hue(rgb, 0.07)
  expect = [colorsys.hsv_to_rgb((h + 0.07) % 1.0, s, v)
            for h, s, v in (colorsys.rgb_to_hsv(*p) for p in rgb.reshape(-1, 3))]
  np.testing.assert_allclose(out.reshape(-1, 3), expect, atol=1e-5)
  gray = np.full((1, 2, 2, 3), 0.4, np.float32)            # no hue: unchanged
  np.testing.assert_allclose(augment.adjust_hue(gray, 0.1), gray, atol=1e-6)
  np.testing.assert_allclose(augment.adjust_hue(rgb, 1.0), rgb, atol=1e-5)   # a full turn


def test_brightness_contrast_saturation_references():
  x = np.random.default_rng(2).random((2, 4, 5, 3)).astype(np.float32)
  np.testing.assert_allclose(augment.adjust_brightness(x, 1.1), np.clip(x * 1.1, 0, 1))
  gray = x[..., 0] * 0.299 + x[..., 1] * 0.587 + x[..., 2] * 0.114
  mean = gray.reshape(2, -1).mean(1)[:, None, None, None]     # per frame
  np.testing.assert_allclose(augment.adjust_contrast(x, 0.8), np.clip(0.8 * x + 0.2 * mean, 0, 1), atol=1e-6)
  np.testing.assert_allclose(augment.adjust_saturation(x, 1.2), np.clip(1.2 * x - 0.2 * gray[..., None], 0, 1),
                             atol=1e-6)
  np.testing.assert_allclose(augment.adjust_saturation(x, 0.0)[..., 0], gray, atol=1e-6)


def test_draw_ranges_and_probabilities():
  rng = np.random.default_rng(3)
  draws = [augment.draw(rng) for _ in range(2000)]
  flips = np.mean([d.flip for d in draws])
  jitters = [d.jitter for d in draws if d.jitter is not None]
  assert 0.45 < flips < 0.55 and 0.45 < len(jitters) / 2000 < 0.55
  for j in jitters:
    assert 0.8 <= j.brightness <= 1.2 and 0.8 <= j.contrast <= 1.2 and 0.8 <= j.saturation <= 1.2
    assert -0.1 <= j.hue <= 0.1 and sorted(j.order) == [0, 1, 2, 3]


def test_one_draw_for_all_frames_of_a_sample():
  frame = np.random.default_rng(4).random((6, 7, 3)).astype(np.float32)
  frames = np.stack([frame, frame, frame])
  jitter = augment.Jitter((3, 0, 2, 1), 1.15, 0.85, 1.1, 0.05)
  out = augment.color_jitter(frames, jitter)
  assert not np.allclose(out[0], frame)
  np.testing.assert_array_equal(out[0], out[1])
  np.testing.assert_array_equal(out[0], out[2])
