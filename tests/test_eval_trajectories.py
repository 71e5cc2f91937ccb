"""Pose evaluation through `evaluate`: pairs in temporal order, chaining per sequence, scores and TUM export, on a
tiny synthetic tree with known poses and injected predictors; and the pose net's convention against training's."""
import argparse
import dataclasses
import json

import jax
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from delightmono_jax import config
from delightmono_jax.eval import evaluate_cli, inference, pose_eval
from delightmono_jax.train.step import model_outputs
from tests import data_trees, train_fixtures

SIZE = 32
FRAMES = 9


def curved_trajectory(frames, seed):
  """Camera-to-world [frames, 4, 4]: rotating and translating along a bend (mm)."""
  rng = np.random.default_rng(seed)
  poses = np.tile(np.eye(4), (frames, 1, 1))
  poses[:, :3, :3] = Rotation.from_rotvec(np.cumsum(rng.normal(0, 0.08, (frames, 3)), 0)).as_matrix()
  poses[:, :3, 3] = np.cumsum(rng.normal(0, 2.0, (frames, 3)) + [0.0, 0.0, 5.0], 0)
  return poses


@pytest.fixture(scope="module")
def tree(tmp_path_factory):
  root = tmp_path_factory.mktemp("synthetic")
  data_trees.make_synthetic(str(root), sequences=2, frames=FRAMES, height=SIZE, width=SIZE)
  poses = {s: curved_trajectory(FRAMES, s) for s in range(2)}
  for s, p in poses.items():
    np.save(root / f"seq_{s:03d}" / "poses.npy", p)
  # the test split: both sequences, seq_001 with a gap (frames 1-3 and 5-7: two runs)
  lines = [f"seq_000\t{n}\tl\n" for n in range(1, FRAMES - 1)] + [f"seq_001\t{n}\tl\n" for n in (1, 2, 3, 5, 6, 7)]
  (root / "splits" / "test_files.txt").write_text("".join(lines))
  return root, poses


def decode_frame(image) -> tuple[int, int]:
  """(sequence, frame) of a data_trees frame from its first pixel (red = 20 + 9 n, green = sequence)."""
  red, green = int(image[0, 0, 0]), int(image[0, 0, 1])
  return green, (red - 20) // 9


def exact_pose_predictor(poses, noise=0.0):
  """Reads the frames of each pair from their content and returns the true rel = inv(P_k) @ P_{k+1}
  (translation perturbed by ``noise`` mm); fails if a pair is not [I_k, I_{k+1}] of one sequence."""
  rng = np.random.default_rng(7)

  def predict(pairs):
    assert pairs.shape[1:] == (SIZE, SIZE, 6) and pairs.dtype == np.uint8
    out = []
    for pair in pairs:
      (s0, k0), (s1, k1) = decode_frame(pair[..., :3]), decode_frame(pair[..., 3:])
      assert s0 == s1 and k1 == k0 + 1, (s0, k0, s1, k1)
      rel = np.linalg.inv(poses[s0][k0]) @ poses[s0][k1]
      rel[:3, 3] += noise * rng.normal(size=3)
      out.append(rel)
    return np.stack(out)

  return predict


def constant_predictor(images):
  b = len(images)
  return {"disp": np.full((b, SIZE, SIZE, 1), 0.02, np.float32), "depth": np.full((b, SIZE, SIZE, 1), 50.0),
          "reflectance": images.astype(np.float32) / 255.0, "light": np.ones((b, SIZE, SIZE, 1), np.float32)}


def small_config():
  cfg = config.Config()
  return dataclasses.replace(cfg, data=dataclasses.replace(cfg.data, height=SIZE, width=SIZE))


def arguments(root, *extra):
  parser = argparse.ArgumentParser()
  evaluate_cli.add_arguments(parser)
  return parser.parse_args(["--checkpoint", "injected", "--data", str(root), "--batch-size", "4", *extra])


def test_exact_relative_poses_give_zero_errors_and_tum_files_of_the_true_trajectory(tree, tmp_path, capsys):
  root, poses = tree
  out = tmp_path / "report"
  report = evaluate_cli.evaluate(arguments(root, "--out", str(out)), small_config(), constant_predictor,
                                 exact_pose_predictor(poses))
  pose = report["pose"]
  assert pose["num_pairs"] == (FRAMES - 2) + 6
  assert pose["snippet"]["ate_mean"] < 1e-4 and pose["snippet"]["re_mean"] < 1e-5
  # seq_000 frames 1..7 -> 8 poses; seq_001 runs 1..3 -> 4 poses and 5..7 -> 4 poses
  assert [(t["sequence"], t["start"], t["num_poses"]) for t in pose["trajectories"]] == [
      ("seq_000", 1, FRAMES - 1), ("seq_001", 1, 4), ("seq_001", 5, 4)]
  assert pose["trajectory_mean"]["ate_rmse"] < 1e-4 and pose["trajectory_mean"]["rpe_rot_deg"] < 1e-3
  # legacy snippets: one per pair, shorter at the end of each run
  assert pose["snippet"]["num_snippets"] == pose["num_pairs"]
  assert "snippet ATE" in capsys.readouterr().out
  saved = json.loads((tmp_path / "report.json").read_text())
  assert saved["pose"]["snippet"] == pose["snippet"]
  folder = tmp_path / "report_trajectories"
  assert sorted(p.name for p in folder.iterdir()) == sorted(
      f"{run}_{kind}.tum" for run in ("seq_000_000001", "seq_001_000001", "seq_001_000005")
      for kind in ("gt", "pred", "pred_sim3"))
  table = np.loadtxt(folder / "seq_001_000005_pred.tum")
  np.testing.assert_array_equal(table[:, 0], [5, 6, 7, 8])
  np.testing.assert_allclose(table[:, 1:4], poses[1][5:9, :3, 3], atol=1e-3)
  quaternions = Rotation.from_matrix(poses[1][5:9, :3, :3]).as_quat()
  quaternions *= np.sign(quaternions[:, 3:])
  np.testing.assert_allclose(table[:, 4:], quaternions, atol=1e-5)


def test_perturbed_relative_poses_give_positive_errors(tree):
  root, poses = tree
  report = evaluate_cli.evaluate(arguments(root), small_config(), constant_predictor,
                                 exact_pose_predictor(poses, noise=1.0))
  assert report["pose"]["snippet"]["ate_mean"] > 0.05 and report["pose"]["trajectory_mean"]["ate_rmse"] > 0.1
  assert report["pose"]["trajectory_mean"]["rpe_trans_rmse"] > 0.1


def test_pose_is_off_with_no_pose_and_an_error_without_ground_truth(tree, tmp_path):
  root, poses = tree
  report = evaluate_cli.evaluate(arguments(root, "--no-pose"), small_config(), constant_predictor,
                                 exact_pose_predictor(poses))
  assert "pose" not in report
  for s in range(2):
    (root / f"seq_{s:03d}" / "poses.npy").rename(tmp_path / f"poses_{s}.npy")
  try:
    assert "pose" not in evaluate_cli.evaluate(arguments(root), small_config(), constant_predictor,
                                               exact_pose_predictor(poses))
    with pytest.raises(ValueError, match="no ground-truth poses"):
      evaluate_cli.evaluate(arguments(root, "--pose"), small_config(), constant_predictor,
                            exact_pose_predictor(poses))
  finally:
    for s in range(2):
      (tmp_path / f"poses_{s}.npy").rename(root / f"seq_{s:03d}" / "poses.npy")


def test_pose_fn_inverts_trainings_target_to_source_transforms():
  """Training's T maps the target (frame 0) into each source; for pair [I_0, I_+1] evaluation's rel maps camera +1
  into camera 0 (rel = inv(T_0_to_+1)), and for pair [I_-1, I_0] it maps camera 0 into camera -1 (= T_0_to_-1)."""
  cfg, networks, variables = train_fixtures.tiny_setup()
  variables["pose"]["params"] = jax.tree.map(lambda x: x * 5.0, variables["pose"]["params"])  # visible motion
  batch = train_fixtures.random_batch(batch_size=2)
  outputs, _ = model_outputs(networks, cfg, variables, batch, train=False)
  transforms = np.asarray(outputs["T"])             # [2 sources (-1, +1), B, 4, 4]
  assert np.abs(transforms - np.eye(4)).max() > 0.05   # an inversion error would show
  rel = inference.pose_fn(networks)
  frames = batch["images_aug"]                      # what the networks see in training
  later = np.asarray(rel(variables, np.concatenate([frames[:, 0], frames[:, 2]], -1)))
  earlier = np.asarray(rel(variables, np.concatenate([frames[:, 1], frames[:, 0]], -1)))
  np.testing.assert_allclose(later @ transforms[1], np.tile(np.eye(4), (2, 1, 1)), atol=1e-4)
  np.testing.assert_allclose(earlier, transforms[0], atol=1e-4)
  # and the chaining convention: rel[k] = inv(P_k) @ P_{k+1} accumulates back to the poses
  poses = curved_trajectory(6, 3)
  chained = pose_eval.accumulate(pose_eval.relative_from_absolute(poses))
  np.testing.assert_allclose(poses[0] @ chained, poses, atol=1e-9)
