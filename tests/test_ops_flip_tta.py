"""Flip test-time augmentation: the combination against a transcription of Monodepth2's, its properties, and the
flip forward of ``inference_fn`` against two plain forwards, on the tiny networks."""
import flax.linen as nn
import jax
import numpy as np
import pytest

from delightmono_jax import models
from delightmono_jax.eval import inference
from delightmono_jax.ops.flip_tta import edge_weights, post_process_disparity
from tests import train_fixtures


def monodepth2_post_process(l_disp, r_disp):
  """Monodepth2's evaluate_depth.batch_post_process_disparity as written there, on [B, H, W] numpy arrays."""
  _, h, w = l_disp.shape
  m_disp = 0.5 * (l_disp + r_disp)
  l, _ = np.meshgrid(np.linspace(0, 1, w), np.linspace(0, 1, h))
  l_mask = (1.0 - np.clip(20 * (l - 0.05), 0, 1))[None, ...]
  r_mask = l_mask[:, :, ::-1]
  return r_mask * l_disp + l_mask * r_disp + (1.0 - l_mask - r_mask) * m_disp


def post(disp, flipped_back):
  return np.asarray(post_process_disparity(np.asarray(disp, np.float32), np.asarray(flipped_back, np.float32)))


def random_pair(shape, seed=0):
  rng = np.random.default_rng(seed)
  return rng.uniform(0.01, 10.0, shape).astype(np.float32), rng.uniform(0.01, 10.0, shape).astype(np.float32)


@pytest.mark.parametrize("shape", [(2, 5, 64, 1), (1, 3, 37, 2), (3, 4, 640, 1)])
def test_matches_monodepth2_on_random_inputs(shape):
  disp, flipped_back = random_pair(shape)
  expected = np.stack([monodepth2_post_process(disp[..., c].astype(np.float64), flipped_back[..., c].astype(np.float64))
                       for c in range(shape[-1])], -1)
  np.testing.assert_allclose(post(disp, flipped_back), expected, rtol=1e-5, atol=1e-6)


def test_edge_weights_ramp_from_one_to_zero_between_5_and_10_percent():
  width = 201
  x = np.linspace(0, 1, width)
  weights = np.asarray(edge_weights(width))
  assert weights.shape == (width,) and weights.dtype == np.float32
  np.testing.assert_array_equal(weights[x <= 0.05 - 1e-6], 1.0)
  np.testing.assert_array_equal(weights[x >= 0.1 + 1e-6], 0.0)
  ramp = (x > 0.05) & (x < 0.1)
  np.testing.assert_allclose(weights[ramp], 1.0 - 20.0 * (x[ramp] - 0.05), atol=1e-6)
  assert (np.diff(weights) <= 0).all()


def test_column_weights_sum_to_one_and_mirror_each_other():
  shape = (1, 2, 50, 1)
  weight_of_disp = post(np.ones(shape), np.zeros(shape))[0, 0, :, 0]
  weight_of_flipped = post(np.zeros(shape), np.ones(shape))[0, 0, :, 0]
  np.testing.assert_allclose(weight_of_disp + weight_of_flipped, 1.0, atol=1e-6)
  assert (weight_of_disp >= 0).all() and (weight_of_flipped >= 0).all()
  np.testing.assert_allclose(weight_of_disp, weight_of_flipped[::-1], atol=1e-6)
  assert weight_of_disp[0] == 0.0 and weight_of_disp[-1] == 1.0 and weight_of_disp[25] == pytest.approx(0.5)


def test_equal_inputs_are_left_as_they_are():
  disp, _ = random_pair((2, 6, 48, 1), seed=1)
  np.testing.assert_allclose(post(disp, disp), disp, rtol=1e-6)


def test_the_edges_come_from_one_prediction_and_the_middle_is_the_mean():
  width = 100
  disp, flipped_back = random_pair((2, 3, width, 1), seed=2)
  out = post(disp, flipped_back)
  x = np.linspace(0, 1, width)
  left, right, middle = x < 0.05 - 1e-6, x > 0.95 + 1e-6, (x > 0.1 + 1e-6) & (x < 0.9 - 1e-6)
  assert left.sum() == right.sum() == 5
  np.testing.assert_array_equal(out[:, :, left], flipped_back[:, :, left])
  np.testing.assert_array_equal(out[:, :, right], disp[:, :, right])
  np.testing.assert_allclose(out[:, :, middle], 0.5 * (disp + flipped_back)[:, :, middle], rtol=1e-6)


def test_mirror_symmetry():
  disp, flipped_back = random_pair((2, 4, 33, 1), seed=3)
  np.testing.assert_allclose(post(disp, flipped_back)[:, :, ::-1], post(flipped_back[:, :, ::-1], disp[:, :, ::-1]),
                             rtol=1e-6)


def test_shape_mismatches_are_errors():
  disp = np.ones((2, 4, 8, 1), np.float32)
  with pytest.raises(ValueError, match=r"flipped_back: got shape \(2, 4, 8, 2\), expected that of disp \(2, 4, 8, 1\)"):
    post_process_disparity(disp, np.ones((2, 4, 8, 2), np.float32))
  with pytest.raises(ValueError, match=r"flipped_back: got shape \(1, 4, 8, 1\)"):
    post_process_disparity(disp, disp[:1])
  with pytest.raises(ValueError, match=r"disp: got shape \(4, 8, 1\), expected \[B, H, W, C\]"):
    post_process_disparity(disp[0], disp[0])


def _images(seed=0, batch=3):
  rng = np.random.default_rng(seed)
  return rng.integers(0, 256, (batch, train_fixtures.H, train_fixtures.W, 3), dtype=np.uint8)


def test_inference_with_flip_tta_is_monodepth2s_combination_of_two_forwards():
  cfg, networks, variables = train_fixtures.tiny_setup()
  images = _images()
  plain = inference.inference_fn(networks, cfg.model)
  tta = jax.device_get(inference.inference_fn(networks, cfg.model, flip_tta=True)(variables,
                                                                                                          images))
  direct = jax.device_get(plain(variables, images))
  flipped = jax.device_get(plain(variables, images[:, :, ::-1]))
  expected = monodepth2_post_process(direct["disp"][..., 0].astype(np.float64),
                                     flipped["disp"][:, :, ::-1, 0].astype(np.float64))
  assert tta["disp"].shape == direct["disp"].shape and tta["disp"].dtype == np.float32
  np.testing.assert_allclose(tta["disp"][..., 0], expected, rtol=1e-5)
  np.testing.assert_allclose(tta["depth"], 1.0 / tta["disp"], rtol=1e-6)
  assert np.abs(tta["disp"] - direct["disp"]).max() > 1e-4 * np.abs(direct["disp"]).max()   # the flip did something
  for key in ("reflectance", "light"):          # of the images alone
    np.testing.assert_allclose(tta[key], direct[key], rtol=1e-6, atol=1e-7)


def test_make_and_load_predictor_pass_flip_tta_on(monkeypatch):
  cfg, networks, variables = train_fixtures.tiny_setup()
  monkeypatch.setattr(models, "build_networks", lambda model_cfg, remat="none": networks)
  monkeypatch.setattr(inference, "_restore", lambda checkpoint: (cfg, variables))
  images = _images(seed=1, batch=2)
  expected = jax.device_get(inference.inference_fn(networks, cfg.model, flip_tta=True)(variables, images))["disp"]
  plain = inference.make_predictor(cfg, variables, outputs=("depth",))(images)["disp"]
  made = inference.make_predictor(cfg, variables, outputs=("depth",), flip_tta=True)
  np.testing.assert_allclose(made(images)["disp"], expected, rtol=1e-6)
  np.testing.assert_allclose(inference.load_predictor("ckpt", outputs=("depth",), flip_tta=True)[1](images)["disp"],
                             expected, rtol=1e-6)
  np.testing.assert_allclose(inference.load_predictors("ckpt", flip_tta=True)[1](images)["disp"], expected, rtol=1e-6)
  assert np.abs(plain - expected).max() > 0


class PointwiseDepth(nn.Module):
  """A depth net of 1x1 convolutions: its output commutes with a horizontal flip."""

  @nn.compact
  def __call__(self, images, train):
    return {0: nn.sigmoid(nn.Conv(1, (1, 1))(nn.elu(nn.Conv(4, (1, 1))(images))))}


def test_a_flip_equivariant_depth_net_is_unchanged_by_flip_tta():
  cfg, networks, _ = train_fixtures.tiny_setup()
  networks = networks._replace(depth=PointwiseDepth())
  variables = models.init_variables(networks, jax.random.key(1), train_fixtures.H, train_fixtures.W)
  images = _images(seed=2)
  plain = inference.inference_fn(networks, cfg.model, outputs=("depth",))(variables, images)["disp"]
  tta = inference.inference_fn(networks, cfg.model, outputs=("depth",), flip_tta=True)(variables, images)["disp"]
  np.testing.assert_allclose(np.asarray(tta), np.asarray(plain), rtol=1e-6)
