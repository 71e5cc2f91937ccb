"""Geometry and sampling against analytic cases and an independent numpy reference."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.test_util import check_grads

from delightmono_jax.ops import geometry, sampling

jax.config.update("jax_enable_x64", False)


def _K(batch, fx=40.0, fy=36.0, cx=15.5, cy=11.5):
  return jnp.tile(jnp.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]], jnp.float32), (batch, 1, 1))


def _numpy_rodrigues(w):
  theta = np.linalg.norm(w)
  if theta == 0:
    return np.eye(3)
  k = w / theta
  kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
  return np.eye(3) + np.sin(theta) * kx + (1 - np.cos(theta)) * kx @ kx


def _numpy_bilinear(image, u, v):
  """Per-point loop reference of border-clamped bilinear sampling (pixel centres at integers)."""
  height, width, _ = image.shape
  out = np.zeros(u.shape + (image.shape[-1],))
  for idx in np.ndindex(u.shape):
    x = min(max(u[idx], 0.0), width - 1.0)
    y = min(max(v[idx], 0.0), height - 1.0)
    x0, y0 = int(np.floor(x)), int(np.floor(y))
    x1, y1 = min(x0 + 1, width - 1), min(y0 + 1, height - 1)
    ax, ay = x - x0, y - y0
    out[idx] = ((1 - ax) * (1 - ay) * image[y0, x0] + ax * (1 - ay) * image[y0, x1]
                + (1 - ax) * ay * image[y1, x0] + ax * ay * image[y1, x1])
  return out


def _numpy_inverse_warp(source, depth, T, K):
  b, height, width, _ = source.shape
  v, u = np.meshgrid(np.arange(height), np.arange(width), indexing="ij")
  pix = np.stack([u, v, np.ones_like(u)], -1).reshape(-1, 3).T.astype(np.float64)
  out = np.zeros(source.shape)
  for i in range(b):
    cam = np.linalg.inv(K[i]) @ pix * depth[i].reshape(1, -1)
    cam_s = T[i][:3, :3] @ cam + T[i][:3, 3:]
    proj = K[i] @ cam_s
    us, vs = proj[0] / proj[2], proj[1] / proj[2]
    out[i] = _numpy_bilinear(source[i].astype(np.float64), us.reshape(height, width), vs.reshape(height, width))
  return out


def test_axisangle_matches_numpy_rodrigues_and_is_a_rotation():
  rng = np.random.default_rng(0)
  w = rng.normal(size=(5, 3)) * np.array([[0.1], [0.3], [0.6], [1.0], [1.5]])
  w[4] = w[4] / np.linalg.norm(w[4]) * 3.0  # a large angle, still below pi
  rot = np.asarray(geometry.rot_from_axisangle(jnp.asarray(w, jnp.float32)))
  for i in range(5):
    np.testing.assert_allclose(rot[i], _numpy_rodrigues(w[i]), atol=2e-6)
    np.testing.assert_allclose(rot[i] @ rot[i].T, np.eye(3), atol=2e-6)
    np.testing.assert_allclose(rot[i] @ w[i], w[i], atol=1e-5)  # the axis is fixed
    angle = np.arccos(np.clip((np.trace(rot[i]) - 1) / 2, -1, 1))
    np.testing.assert_allclose(angle, np.linalg.norm(w[i]), atol=1e-3)


def test_invert_gives_the_inverse_transform():
  rng = np.random.default_rng(1)
  aa = jnp.asarray(rng.normal(size=(4, 3)) * 0.3, jnp.float32)
  t = jnp.asarray(rng.normal(size=(4, 3)), jnp.float32)
  forward = geometry.transformation_from_parameters(aa, t)
  inverse = geometry.transformation_from_parameters(aa, t, invert=True)
  np.testing.assert_allclose(np.asarray(forward @ inverse), np.tile(np.eye(4), (4, 1, 1)), atol=1e-5)
  np.testing.assert_allclose(np.asarray(forward[:, :3, 3]), np.asarray(t), atol=1e-6)
  np.testing.assert_allclose(np.asarray(forward[:, 3]), np.tile([0, 0, 0, 1.0], (4, 1)))


def test_zero_rotation_has_finite_exact_gradient():
  jac = jax.jacfwd(geometry.rot_from_axisangle)(jnp.zeros(3))
  assert np.all(np.isfinite(np.asarray(jac)))
  # dR/dw_k at w = 0 is the generator [e_k]x.
  for k in range(3):
    e = np.zeros(3)
    e[k] = 1.0
    expected = np.array([[0, -e[2], e[1]], [e[2], 0, -e[0]], [-e[1], e[0], 0]])
    np.testing.assert_allclose(np.asarray(jac[..., k]), expected, atol=1e-6)
  grad_rev = jax.grad(lambda w: jnp.sum(geometry.rot_from_axisangle(w) ** 3))(jnp.zeros(3))
  assert np.all(np.isfinite(np.asarray(grad_rev)))


def test_axisangle_gradients_match_finite_differences():
  check_grads(geometry.rot_from_axisangle, (jnp.array([0.3, -0.2, 0.5]),), order=1, modes=("rev", "fwd"),
              atol=1e-2, rtol=1e-2)


def test_identity_pose_returns_the_source_exactly():
  source = jax.random.uniform(jax.random.PRNGKey(0), (2, 24, 32, 3))
  depth = jax.random.uniform(jax.random.PRNGKey(1), (2, 24, 32, 1), minval=1.0, maxval=10.0)
  warped, valid = geometry.inverse_warp(source, depth, jnp.tile(jnp.eye(4), (2, 1, 1)), _K(2))
  np.testing.assert_allclose(np.asarray(warped), np.asarray(source), atol=1e-5)
  assert float(valid.min()) == 1.0


def test_fronto_parallel_plane_matches_analytic_correspondence():
  # Plane at Z, camera translated by t: u_s = u + fx (tx + u' tz...) analytic for pure x/y translation.
  z, tx, ty = 4.0, 0.3, -0.2
  depth = jnp.full((1, 24, 32, 1), z)
  K = _K(1)
  T = jnp.eye(4).at[0, 3].set(tx).at[1, 3].set(ty)[None]
  uv, zs = geometry.project(geometry.backproject(depth, jnp.linalg.inv(K)), K, T)
  v, u = np.meshgrid(np.arange(24), np.arange(32), indexing="ij")
  np.testing.assert_allclose(np.asarray(uv[0, ..., 0]), u + 40.0 * tx / z, atol=1e-4)
  np.testing.assert_allclose(np.asarray(uv[0, ..., 1]), v + 36.0 * ty / z, atol=1e-4)
  np.testing.assert_allclose(np.asarray(zs), z, atol=1e-5)
  # Forward motion tz: u_s - cx = (u - cx) * z / (z - tz).
  tz = 1.0
  T = jnp.eye(4).at[2, 3].set(-tz)[None]
  uv, zs = geometry.project(geometry.backproject(depth, jnp.linalg.inv(K)), K, T)
  np.testing.assert_allclose(np.asarray(uv[0, ..., 0]), 15.5 + (u - 15.5) * z / (z - tz), atol=1e-4)
  np.testing.assert_allclose(np.asarray(zs), z - tz, atol=1e-5)


def test_pure_rotation_warp_does_not_depend_on_depth():
  source = jax.random.uniform(jax.random.PRNGKey(2), (1, 24, 32, 3))
  T = geometry.transformation_from_parameters(jnp.array([[0.02, -0.03, 0.05]]), jnp.zeros((1, 3)))
  near, _ = geometry.inverse_warp(source, jnp.full((1, 24, 32, 1), 1.0), T, _K(1))
  far, _ = geometry.inverse_warp(source, jax.random.uniform(jax.random.PRNGKey(3), (1, 24, 32, 1), minval=2,
                                                            maxval=50), T, _K(1))
  np.testing.assert_allclose(np.asarray(near), np.asarray(far), atol=1e-5)
  assert float(jnp.abs(near - source).max()) > 0.05  # the rotation did move the image


def test_inverse_warp_matches_numpy_reference():
  rng = np.random.default_rng(3)
  source = rng.uniform(size=(2, 12, 16, 3)).astype(np.float32)
  depth = rng.uniform(2.0, 6.0, size=(2, 12, 16, 1)).astype(np.float32)
  T = np.asarray(geometry.transformation_from_parameters(jnp.asarray(rng.normal(size=(2, 3)) * 0.05, jnp.float32),
                                                         jnp.asarray(rng.normal(size=(2, 3)) * 0.2, jnp.float32)))
  K = np.asarray(_K(2, 20.0, 18.0, 7.5, 5.5))
  warped, valid = jax.jit(geometry.inverse_warp)(source, depth, T, K)
  np.testing.assert_allclose(np.asarray(warped), _numpy_inverse_warp(source, depth, T, K), atol=1e-5)
  assert 0.0 < float(valid.mean()) <= 1.0


def test_valid_mask_flags_points_outside_and_behind():
  depth = jnp.full((1, 12, 16, 1), 2.0)
  K = _K(1, 20.0, 18.0, 7.5, 5.5)
  shift = jnp.eye(4).at[0, 3].set(0.5)[None]  # 5 px to the right: the right 5 columns leave the image
  _, valid = geometry.inverse_warp(jnp.zeros((1, 12, 16, 1)), depth, shift, K)
  np.testing.assert_array_equal(np.asarray(valid[0, :, :, 0]).sum(axis=0), [12] * 11 + [0] * 5)
  behind = jnp.eye(4).at[2, 3].set(-3.0)[None]
  _, valid = geometry.inverse_warp(jnp.zeros((1, 12, 16, 1)), depth, behind, K)
  assert float(valid.max()) == 0.0


def test_bilinear_sample_matches_loop_reference_with_border_clamping():
  rng = np.random.default_rng(4)
  image = rng.uniform(size=(2, 7, 9, 2)).astype(np.float32)
  uv = rng.uniform(-3, 12, size=(2, 5, 6, 2)).astype(np.float32)
  out = np.asarray(sampling.bilinear_sample(jnp.asarray(image), jnp.asarray(uv)))
  for i in range(2):
    np.testing.assert_allclose(out[i], _numpy_bilinear(image[i], uv[i, ..., 0], uv[i, ..., 1]), atol=1e-5)


def test_bilinear_sample_gradients_off_grid():
  rng = np.random.default_rng(5)
  image = jnp.asarray(rng.uniform(size=(1, 6, 7, 2)), jnp.float32)
  uv = jnp.asarray(rng.uniform(0.5, 5.0, size=(1, 4, 4, 2)), jnp.float32)
  uv = uv + 0.25 - (uv % 1.0) * 0.5  # keep every coordinate away from integers (kinks of bilinear)
  check_grads(sampling.bilinear_sample, (image, uv), order=1, modes=("rev",), atol=1e-2, rtol=1e-2, eps=1e-3)


@pytest.mark.parametrize("bad_K", [jnp.eye(3), jnp.zeros((1, 4, 4)), jnp.zeros((1, 3, 4))])
def test_bad_K_shapes_raise_naming_K(bad_K):
  with pytest.raises(ValueError, match=r"K: got shape .* expected \[B, 3, 3\]"):
    geometry.inverse_warp(jnp.zeros((1, 4, 4, 3)), jnp.ones((1, 4, 4, 1)), jnp.eye(4)[None], bad_K)


def test_depth_with_channels_and_mismatched_sizes_raise():
  with pytest.raises(ValueError, match=r"depth: got shape \(1, 4, 4, 3\), expected \[B, H, W, 1\]"):
    geometry.inverse_warp(jnp.zeros((1, 4, 4, 3)), jnp.ones((1, 4, 4, 3)), jnp.eye(4)[None], _K(1))
  with pytest.raises(ValueError, match="source has shape .* depth has shape"):
    geometry.inverse_warp(jnp.zeros((1, 4, 4, 3)), jnp.ones((1, 8, 8, 1)), jnp.eye(4)[None], _K(1))
  with pytest.raises(ValueError, match="T: got shape"):
    geometry.inverse_warp(jnp.zeros((1, 4, 4, 3)), jnp.ones((1, 4, 4, 1)), jnp.eye(3)[None], _K(1))


def test_relative_transforms_map_the_target_camera_into_each_source():
  rng = np.random.default_rng(3)
  poses = np.tile(np.eye(4), (2, 3, 1, 1))
  for b in range(2):
    for f in range(3):
      poses[b, f, :3, :3], poses[b, f, :3, 3] = _numpy_rodrigues(rng.normal(size=3) * 0.2), rng.normal(size=3) * 10
  T = np.asarray(geometry.relative_transforms(jnp.asarray(poses, jnp.float32), 0.01))
  assert T.shape == (2, 2, 4, 4)
  point_world = np.array([1.0, -2.0, 30.0, 1.0])
  for b in range(2):
    in_target = np.linalg.inv(poses[b, 0]) @ point_world
    for s in range(2):
      in_source = np.linalg.inv(poses[b, s + 1]) @ point_world
      # rotation as is, translation scaled: a point at 0.01 x its distance lands at 0.01 x its source position
      np.testing.assert_allclose(T[s, b, :3, :3] @ (0.01 * in_target[:3]) + T[s, b, :3, 3], 0.01 * in_source[:3],
                                 atol=1e-5)

