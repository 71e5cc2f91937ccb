"""The IRD model: light field, attenuation, reconstruction, percentile ratio."""
import jax
import jax.numpy as jnp
import numpy as np
from jax.test_util import check_grads

from delightmono_jax.ops import illumination

H, W = 9, 11  # centre (0.5, 0.5) falls exactly on pixel (5, 4)


def _numpy_light_field(theta, center, height, width, size=None):
  """Distances in pixels divided by ``size`` (default the width)."""
  size = width if size is None else size
  v, u = np.meshgrid(np.arange(height), np.arange(width), indexing="ij")
  cu, cv = center[0] * (width - 1), center[1] * (height - 1)
  dist = np.sqrt(((u - cu) / size) ** 2 + ((v - cv) / size) ** 2 + illumination.LIGHT_EPS)
  return (1 + dist) ** (-theta)


def test_light_field_units_measure_pixel_distances_in_the_chosen_length():
  theta, center = jnp.array([2.0]), jnp.array([[0.3, 0.8]])
  for units, size in (("width", W), ("height", H), ("diagonal", np.hypot(W, H))):
    light = np.asarray(illumination.light_field(theta, center, H, W, units))[0, ..., 0]
    np.testing.assert_allclose(light, _numpy_light_field(2.0, np.asarray(center[0]), H, W, size), rtol=1e-5)
  # longer units: the field falls more slowly away from the centre
  fields = [np.asarray(illumination.light_field(theta, center, H, W, u)) for u in ("height", "width", "diagonal")]
  assert np.all(fields[0] <= fields[1] + 1e-7) and np.all(fields[1] <= fields[2] + 1e-7)
  with np.testing.assert_raises_regex(ValueError, "units 'mm'"):
    illumination.light_field(theta, center, H, W, "mm")


def test_light_field_matches_formula_is_one_at_centre_and_falls_monotonically():
  theta = jnp.array([0.5, 3.0])
  center = jnp.array([[0.5, 0.5], [0.2, 0.9]])
  light = np.asarray(illumination.light_field(theta, center, H, W))
  assert light.shape == (2, H, W, 1)
  for i in range(2):
    np.testing.assert_allclose(light[i, ..., 0], _numpy_light_field(float(theta[i]), np.asarray(center[i]), H, W),
                               rtol=1e-5)
  np.testing.assert_allclose(light[0, 4, 5, 0], 1.0, atol=1e-3)
  assert light.max() <= 1.0
  row = light[0, 4, 5:, 0]
  assert np.all(np.diff(row) < 0)
  assert np.all(np.diff(light[0, 4:, 5, 0]) < 0)


def test_light_field_gradients_and_finite_at_centre():
  check_grads(lambda t, c: illumination.light_field(t, c, H, W), (jnp.array([1.3]), jnp.array([[0.37, 0.61]])),
              order=1, modes=("rev",), atol=1e-2, rtol=1e-2, eps=1e-3)
  grads = jax.grad(lambda t, c: illumination.light_field(t, c, H, W).sum(), argnums=(0, 1))(
      jnp.array([1.0]), jnp.array([[0.5, 0.5]]))
  assert all(np.all(np.isfinite(np.asarray(g))) for g in grads)
  at_centre = jax.grad(lambda c: illumination.light_field(jnp.array([2.0]), c, H, W)[0, 4, 5, 0])(
      jnp.array([[0.5, 0.5]]))
  assert np.all(np.isfinite(np.asarray(at_centre)))


def test_light_params_activations():
  theta, center = illumination.light_params(jnp.array([[0.0, 0.0, 100.0], [-50.0, -100.0, 0.0]]), center_range=2.0)
  np.testing.assert_allclose(np.asarray(theta), [np.log(2.0), 0.0], atol=1e-6)
  np.testing.assert_allclose(np.asarray(center), [[0.5, 1.5], [-0.5, 0.5]], atol=1e-6)


def test_attenuation_is_scale_invariant_and_farther_is_darker():
  depth = jax.random.uniform(jax.random.PRNGKey(0), (2, 5, 6, 1), minval=1.0, maxval=5.0)
  a = illumination.attenuation(depth, 0.2)
  np.testing.assert_allclose(np.asarray(a), np.asarray(illumination.attenuation(depth * 37.0, 0.2)), rtol=1e-6)
  expected = np.exp(-0.2 * np.asarray(depth) / np.asarray(depth).mean(axis=(1, 2, 3), keepdims=True))
  np.testing.assert_allclose(np.asarray(a), expected, rtol=1e-6)
  flat = np.asarray(depth).reshape(-1)
  order = np.argsort(flat[:30])
  assert np.all(np.diff(np.asarray(a).reshape(-1)[:30][order]) <= 0)


def test_raw_attenuation_uses_the_depth_in_its_units():
  depth = jax.random.uniform(jax.random.PRNGKey(1), (2, 5, 6, 1), minval=0.5, maxval=5.0)
  raw = np.asarray(illumination.attenuation(depth, 0.2, normalise=False))
  np.testing.assert_allclose(raw, np.exp(-0.2 * np.asarray(depth)), rtol=1e-6)
  assert not np.allclose(raw, np.asarray(illumination.attenuation(depth * 3.0, 0.2, normalise=False)))
  composed = illumination.ird_compose(jnp.ones((2, 5, 6, 3)), jnp.ones((2, 5, 6, 1)), depth, 0.2, normalise=False)
  np.testing.assert_allclose(np.asarray(composed), np.repeat(raw, 3, -1), rtol=1e-6)


def test_ird_compose_and_degrade():
  rng = np.random.default_rng(0)
  r = jnp.asarray(rng.uniform(size=(1, H, W, 3)), jnp.float32)
  light = illumination.light_field(jnp.array([1.5]), jnp.array([[0.4, 0.5]]), H, W)
  depth = jnp.asarray(rng.uniform(1, 3, size=(1, H, W, 1)), jnp.float32)
  composed = illumination.ird_compose(r, light, depth, 0.2)
  np.testing.assert_allclose(np.asarray(composed), np.asarray(r * light * illumination.attenuation(depth, 0.2)),
                             rtol=1e-6)
  bright = illumination.degrade(r * 4.0, light, depth, 0.2)
  assert float(bright.max()) <= 1.0 and float(bright.min()) >= 0.0
  check_grads(lambda r_, d_: illumination.ird_compose(r_, light, d_, 0.2), (r, depth), order=1, modes=("rev",),
              atol=1e-2, rtol=1e-2, eps=1e-3)
  check_grads(lambda d_: illumination.attenuation(d_, 0.3), (depth,), order=1, modes=("rev", "fwd"), atol=1e-2,
              rtol=1e-2, eps=1e-3)


def test_percentile_ratio_matches_numpy_and_has_gradients():
  rng = np.random.default_rng(1)
  x = rng.uniform(0.01, 1.0, size=(3, 10, 13, 3)).astype(np.float32)
  grey = x.mean(-1).reshape(3, -1)
  expected = np.percentile(grey, 95, axis=1) / (np.percentile(grey, 20, axis=1) + 1e-3)
  np.testing.assert_allclose(np.asarray(illumination.percentile_ratio(jnp.asarray(x))), expected, rtol=1e-5)
  one = np.asarray(illumination.percentile_ratio(jnp.asarray(x[..., :1]), hi=80.0, lo=10.0, eps=0.0))
  g = x[..., 0].reshape(3, -1)
  np.testing.assert_allclose(one, np.percentile(g, 80, axis=1) / np.percentile(g, 10, axis=1), rtol=1e-5)
  check_grads(illumination.percentile_ratio, (jnp.asarray(x[:1]),), order=1, modes=("rev",), atol=1e-2, rtol=2e-2,
              eps=1e-4)


def test_grey_images_and_the_ratio_on_each():
  rng = np.random.default_rng(2)
  x = rng.uniform(0.01, 1.0, size=(2, 6, 7, 3)).astype(np.float32)
  refs = {"mean": x.mean(-1), "luma": x @ np.array([0.299, 0.587, 0.114], np.float32), "max": x.max(-1)}
  for kind, grey in refs.items():
    np.testing.assert_allclose(np.asarray(illumination.grey_image(jnp.asarray(x), kind)), grey, rtol=1e-6)
    flat = grey.reshape(2, -1)
    expected = np.percentile(flat, 95, axis=1) / (np.percentile(flat, 20, axis=1) + 1e-3)
    np.testing.assert_allclose(np.asarray(illumination.percentile_ratio(jnp.asarray(x), grey=kind)), expected,
                               rtol=1e-5)
    # a one-channel map (the light field) is its own grey image whatever the kind
    np.testing.assert_array_equal(np.asarray(illumination.grey_image(jnp.asarray(x[..., :1]), kind)), x[..., 0])
  with np.testing.assert_raises_regex(ValueError, "grey image 'hsv'"):
    illumination.grey_image(jnp.asarray(x), "hsv")
