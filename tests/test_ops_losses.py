"""SSIM, photometric error, min-reprojection and smoothness against independent numpy references."""
import jax
import jax.numpy as jnp
import numpy as np
from jax.test_util import check_grads
from numpy.lib.stride_tricks import sliding_window_view

from delightmono_jax.ops import losses


def _numpy_ssim_loss(x, y):
  def mean3(a):
    padded = np.pad(a, ((0, 0), (1, 1), (1, 1), (0, 0)), mode="reflect")
    return sliding_window_view(padded, (3, 3), axis=(1, 2)).mean(axis=(-1, -2))
  mx, my = mean3(x), mean3(y)
  sx = mean3(x * x) - mx**2
  sy = mean3(y * y) - my**2
  sxy = mean3(x * y) - mx * my
  c1, c2 = 0.01**2, 0.03**2
  ssim = (2 * mx * my + c1) * (2 * sxy + c2) / ((mx**2 + my**2 + c1) * (sx + sy + c2))
  return np.clip((1 - ssim) / 2, 0, 1)


def test_ssim_loss_matches_numpy_reference():
  rng = np.random.default_rng(0)
  x = rng.uniform(size=(2, 9, 12, 3))
  y = np.clip(x + rng.normal(scale=0.2, size=x.shape), 0, 1)
  out = np.asarray(losses.ssim_loss(jnp.asarray(x, jnp.float32), jnp.asarray(y, jnp.float32)))
  np.testing.assert_allclose(out, _numpy_ssim_loss(x, y), atol=1e-4)
  assert float(jnp.abs(losses.ssim_loss(jnp.asarray(x, jnp.float32), jnp.asarray(x, jnp.float32))).max()) < 1e-4


def test_ssim_gradients():
  rng = np.random.default_rng(1)
  x = jnp.asarray(rng.uniform(size=(1, 6, 7, 1)), jnp.float32)
  y = jnp.asarray(rng.uniform(size=(1, 6, 7, 1)), jnp.float32)
  check_grads(lambda a: losses.ssim_loss(a, y), (x,), order=1, modes=("rev",), atol=2e-2, rtol=2e-2, eps=1e-3)


def test_photometric_error_weights_ssim_and_l1():
  rng = np.random.default_rng(2)
  x = rng.uniform(size=(1, 8, 8, 3)).astype(np.float32)
  y = rng.uniform(size=(1, 8, 8, 3)).astype(np.float32)
  expected = 0.85 * _numpy_ssim_loss(x, y).mean(-1, keepdims=True) + 0.15 * np.abs(x - y).mean(-1, keepdims=True)
  out = losses.photometric_error(jnp.asarray(x), jnp.asarray(y))
  assert out.shape == (1, 8, 8, 1)
  np.testing.assert_allclose(np.asarray(out), expected, atol=1e-4)


def test_min_reprojection_takes_the_minimum_and_automasks():
  warped = jnp.array([[[[0.5, 0.2]], [[0.1, 0.9]]]])  # [1, 2, 1, 2]
  identity = jnp.array([[[[0.05, 0.6]], [[0.7, 0.8]]]])
  plain = losses.min_reprojection(warped, None, None)
  np.testing.assert_allclose(np.asarray(plain)[0, :, 0, 0], [0.2, 0.1])
  masked = losses.min_reprojection(warped, identity, jax.random.PRNGKey(0))
  np.testing.assert_allclose(np.asarray(masked)[0, :, 0, 0], [0.05, 0.1], atol=1e-4)
  # gradient flows only to the winning warped error
  grad = jax.grad(lambda w: losses.min_reprojection(w, identity, None).sum())(warped)
  np.testing.assert_allclose(np.asarray(grad)[0, :, 0], [[0, 0], [1, 0]])


def test_masked_min_reprojection_takes_the_minimum_over_valid_candidates_and_needs_a_valid_warp():
  # 4 pixels x 2 sources, [1, 4, 1, 2]; per pixel: the warped errors, their validity, the identity errors, theirs
  warped = jnp.array([[[[0.1, 0.4]], [[0.3, 0.2]], [[0.5, 0.6]], [[0.3, 0.7]]]])
  warped_valid = jnp.array([[[[0.0, 1.0]], [[1.0, 1.0]], [[0.0, 0.0]], [[1.0, 0.0]]]])
  identity = jnp.array([[[[0.9, 0.9]], [[0.05, 0.8]], [[0.01, 0.01]], [[0.2, 0.25]]]])
  identity_valid = jnp.array([[[[1.0, 1.0]], [[0.0, 1.0]], [[1.0, 1.0]], [[0.0, 1.0]]]])
  error, valid = losses.masked_min_reprojection(warped, warped_valid, identity, identity_valid, None)
  # pixel 0: the smallest warped error (0.1) is invalid, 0.4 wins; pixel 1: the invalid identity 0.05 does not win;
  # pixel 2: no valid warp, so the pixel does not count, although its identity candidates are valid; pixel 3: the
  # valid identity 0.25 beats the one valid warp (0.3), the invalid identity 0.2 does not
  np.testing.assert_allclose(np.asarray(valid)[0, :, 0, 0], [1, 1, 0, 1])
  np.testing.assert_allclose(np.asarray(error)[0, [0, 1, 3], 0, 0], [0.4, 0.2, 0.25], rtol=1e-6)
  ones = jnp.ones_like(warped)
  everything, all_valid = losses.masked_min_reprojection(warped, ones, identity, ones, None)
  np.testing.assert_array_equal(np.asarray(everything), np.asarray(losses.min_reprojection(warped, identity, None)))
  assert float(all_valid.min()) == 1.0
  without_automask, _ = losses.masked_min_reprojection(warped, warped_valid, None, None, None)
  np.testing.assert_allclose(np.asarray(without_automask)[0, [0, 1, 3], 0, 0], [0.4, 0.2, 0.3], rtol=1e-6)


def test_smoothness_matches_numpy_and_is_zero_on_constant_disparity():
  rng = np.random.default_rng(3)
  disp = rng.uniform(size=(2, 6, 7, 1))
  image = rng.uniform(size=(2, 6, 7, 3))
  dx = np.abs(np.diff(disp, axis=2)) * np.exp(-np.abs(np.diff(image, axis=2)).mean(-1, keepdims=True))
  dy = np.abs(np.diff(disp, axis=1)) * np.exp(-np.abs(np.diff(image, axis=1)).mean(-1, keepdims=True))
  out = losses.smoothness_loss(jnp.asarray(disp, jnp.float32), jnp.asarray(image, jnp.float32))
  np.testing.assert_allclose(float(out), dx.mean() + dy.mean(), rtol=1e-5)
  assert float(losses.smoothness_loss(jnp.ones((1, 6, 7, 1)), jnp.asarray(image[:1], jnp.float32))) == 0.0
