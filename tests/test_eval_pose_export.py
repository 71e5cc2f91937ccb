"""Pose scores (snippet ATE, Sim(3) ATE/RPE, TUM) and exports (point cloud round trip, PNG formats)."""
import cv2
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from delightmono_jax.data import image_io
from delightmono_jax.eval import export, pose_eval
from delightmono_jax.ops import geometry


def smooth_trajectory(n=20, seed=0):
  """Camera-to-world poses [n, 4, 4] with varying rotation and translation."""
  rng = np.random.default_rng(seed)
  poses = np.tile(np.eye(4), (n, 1, 1))
  rotvec = np.cumsum(rng.normal(0, 0.05, (n, 3)), 0)
  poses[:, :3, :3] = Rotation.from_rotvec(rotvec).as_matrix()
  poses[:, :3, 3] = np.cumsum(rng.normal(0, 1.0, (n, 3)) + [0, 0, 2.0], 0)
  return poses


def similarity(poses, scale, rotation, translation):
  out = poses.copy()
  out[:, :3, :3] = rotation @ poses[:, :3, :3]
  out[:, :3, 3] = scale * poses[:, :3, 3] @ rotation.T + translation
  return out


def test_sim3_copy_has_zero_ate_and_rpe_and_perturbed_does_not():
  gt = smooth_trajectory()
  rotation = Rotation.from_rotvec([0.3, -1.1, 0.7]).as_matrix()
  pred = similarity(gt, 0.37, rotation, np.array([5.0, -2.0, 40.0]))
  errors = pose_eval.trajectory_errors(gt, pred)
  assert errors["ate_rmse"] < 1e-9 and errors["rpe_trans_rmse"] < 1e-9 and errors["rpe_rot_deg"] < 1e-6
  noisy = pred.copy()
  noisy[:, :3, 3] += np.random.default_rng(1).normal(0, 0.2, (len(gt), 3))
  assert pose_eval.trajectory_errors(gt, noisy)["ate_rmse"] > 0.1


def test_umeyama_recovers_the_similarity():
  rng = np.random.default_rng(2)
  source = rng.normal(size=(30, 3))
  rotation = Rotation.from_rotvec([0.5, 0.2, -0.4]).as_matrix()
  scale, r, t = pose_eval.umeyama(source, 2.5 * source @ rotation.T + [1.0, 2.0, 3.0])
  assert scale == pytest.approx(2.5)
  np.testing.assert_allclose(r, rotation, atol=1e-10)
  np.testing.assert_allclose(t, [1.0, 2.0, 3.0], atol=1e-10)


def test_snippet_ate_is_zero_for_scaled_world_copy_and_positive_when_perturbed():
  gt = smooth_trajectory()
  rotation = Rotation.from_rotvec([1.0, 0.1, -0.2]).as_matrix()
  pred = similarity(gt, 3.0, rotation, np.array([1.0, 1.0, 1.0]))
  gt_rel, pred_rel = pose_eval.relative_from_absolute(gt), pose_eval.relative_from_absolute(pred)
  result = pose_eval.snippet_ate(gt_rel, pred_rel)
  assert result["ate_mean"] < 1e-9 and result["re_mean"] < 1e-7
  assert result["num_snippets"] == len(gt_rel)
  pred_rel[:, :3, 3] += np.random.default_rng(3).normal(0, 0.3, (len(gt_rel), 3))
  assert pose_eval.snippet_ate(gt_rel, pred_rel)["ate_mean"] > 0.01


def test_snippet_ate_hand_computed():
  # gt moves +1 in x per frame; prediction moves +1 in y: after first-frame alignment the best scale is 0.
  step = lambda dx, dy: np.array([[1, 0, 0, dx], [0, 1, 0, dy], [0, 0, 1, 0], [0, 0, 0, 1]], float)
  gt = np.stack([step(1, 0)] * 4)
  pred = np.stack([step(0, 1)] * 4)
  result = pose_eval.snippet_ate(gt, pred, track_length=5)
  expected_first = np.sqrt(0 + 1 + 4 + 9 + 16) / 5        # |g| of positions 0..4, scale 0
  assert result["num_snippets"] == 4
  ates = [np.sqrt(sum(k * k for k in range(m + 1))) / (m + 1) for m in (4, 3, 2, 1)]
  assert result["ate_mean"] == pytest.approx(np.mean(ates))
  assert ates[0] == pytest.approx(expected_first)


def test_accumulate_inverts_relative_from_absolute():
  gt = smooth_trajectory(6)
  gt = np.linalg.inv(gt[0]) @ gt
  np.testing.assert_allclose(pose_eval.accumulate(pose_eval.relative_from_absolute(gt)), gt, atol=1e-9)


def test_quaternion_matches_scipy_and_tum_file(tmp_path):
  rotations = Rotation.from_rotvec(np.random.default_rng(4).normal(0, 1.5, (50, 3)))
  rotations = Rotation.concatenate([rotations, Rotation.from_rotvec([[np.pi, 0, 0], [0, np.pi * 0.999, 0]])])
  for rotation in rotations:
    q = pose_eval.quaternion_from_rotation(rotation.as_matrix())
    ref = rotation.as_quat()
    ref = ref if ref[3] >= 0 else -ref
    np.testing.assert_allclose(np.abs(q @ ref), 1.0, atol=1e-9)
  poses = smooth_trajectory(5)
  path = tmp_path / "traj.txt"
  pose_eval.write_tum(path, poses, timestamps=np.arange(5) * 0.1)
  rows = np.loadtxt(path)
  assert rows.shape == (5, 8)
  np.testing.assert_allclose(rows[:, 0], np.arange(5) * 0.1)
  np.testing.assert_allclose(rows[:, 1:4], poses[:, :3, 3], atol=1e-8)
  np.testing.assert_allclose(Rotation.from_quat(rows[:, 4:]).as_matrix(), poses[:, :3, :3], atol=1e-7)


def test_depth_to_points_reprojects_to_the_depth():
  rng = np.random.default_rng(5)
  depth = rng.uniform(30, 150, (12, 16)).astype(np.float32)
  K = np.array([[0.82 * 16, 0, 0.5 * 16], [0, 1.02 * 12, 0.5 * 12], [0, 0, 1]], np.float32)
  points = export.depth_to_points(depth, K)
  assert points.shape == (12, 16, 3)
  uv, z = geometry.project(jnp.asarray(points)[None], jnp.asarray(K)[None], jnp.eye(4)[None])
  np.testing.assert_allclose(np.asarray(z)[0, ..., 0], depth, rtol=1e-6)
  v, u = np.meshgrid(np.arange(12), np.arange(16), indexing="ij")
  np.testing.assert_allclose(np.asarray(uv)[0], np.stack([u, v], -1), atol=1e-3)
  np.testing.assert_allclose(points[3, 5], depth[3, 5] * np.linalg.inv(K) @ [5, 3, 1], rtol=1e-5)


@pytest.mark.parametrize("binary", [True, False])
def test_ply_round_trip(tmp_path, binary):
  rng = np.random.default_rng(6)
  points = rng.normal(size=(7, 3)).astype(np.float32)
  points[2] = np.nan                                   # dropped
  colors = rng.integers(0, 256, (7, 3)).astype(np.uint8)
  path = tmp_path / "cloud.ply"
  export.write_ply(path, points, colors, binary=binary)
  read_points, read_colors = export.read_ply(path)
  keep = [0, 1, 3, 4, 5, 6]
  np.testing.assert_allclose(read_points, points[keep], atol=1e-5)
  np.testing.assert_array_equal(read_colors, colors[keep])
  assert b"element vertex 6" in path.read_bytes()[:200]


def test_depth_png_scale_invalid_and_out_of_range(tmp_path):
  """Invalid and out-of-range depths are 0 (a clipped 255.996 would read back as a real depth)."""
  depth = np.array([[0.0, 1.0, 37.25], [np.nan, 255.99, 400.0], [-1.0, np.inf, 255.996]])
  png = image_io.depth_to_png(depth)
  np.testing.assert_array_equal(png, [[0, 256, 9536], [0, 65533, 0], [0, 0, 65535]])
  path = tmp_path / "d.png"
  image_io.write_image(path, png)
  back = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
  assert back.dtype == np.uint16
  np.testing.assert_array_equal(back, png)


def test_colour_depth_near_is_the_top_of_the_colormap():
  depth = np.linspace(10, 100, 40).reshape(5, 8)
  colour = export.colorize_depth(depth)
  top = cv2.applyColorMap(np.array([[255]], np.uint8), export.COLORMAP)[0, 0]
  bottom = cv2.applyColorMap(np.array([[0]], np.uint8), export.COLORMAP)[0, 0]
  np.testing.assert_array_equal(colour[0, 0], top)
  np.testing.assert_array_equal(colour[-1, -1], bottom)


def test_write_image_raises_on_bad_path(tmp_path):
  with pytest.raises(ValueError, match="cannot write image .*missing_dir/x.png"):
    image_io.write_image(tmp_path / "missing_dir" / "x.png", np.zeros((2, 2), np.uint8))
