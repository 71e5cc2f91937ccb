"""Pose scores: the legacy 5-frame-snippet ATE (SfMLearner / Monodepth2 / AF-SfMLearner) and full-trajectory
Sim(3)-aligned ATE and RPE, plus TUM export.

Relative poses ``rel [N, 4, 4]``: ``rel[k]`` maps points of camera k+1 into camera k, i.e. ``T_t_to_s`` with
t = k+1, s = k (for camera-to-world poses P: ``rel[k] = inv(P[k]) @ P[k+1]``). Chaining them from the identity
gives camera-to-world poses in the frame of camera 0 (:func:`accumulate`).
"""
import numpy as np


def accumulate(relative) -> np.ndarray:
  """rel [N, 4, 4] -> camera-to-world [N + 1, 4, 4], ``P[0] = I``, ``P[k + 1] = P[k] @ rel[k]``."""
  poses = [np.eye(4)]
  for transform in np.asarray(relative, np.float64):
    poses.append(poses[-1] @ transform)
  return np.stack(poses)


def relative_from_absolute(poses) -> np.ndarray:
  """camera-to-world [N, 4, 4] -> rel [N - 1, 4, 4]."""
  poses = np.asarray(poses, np.float64)
  return np.linalg.inv(poses[:-1]) @ poses[1:]


def _rotation_angle(rotation) -> float:
  """Angle (radians) of a 3x3 rotation, by arctan2 of the doubled sine and cosine (as AF-SfMLearner)."""
  s = np.linalg.norm([rotation[0, 1] - rotation[1, 0], rotation[1, 2] - rotation[2, 1],
                      rotation[0, 2] - rotation[2, 0]])
  return float(np.arctan2(s, np.trace(rotation) - 1.0))


def snippet_errors(gt_relative, pred_relative, track_length: int = 5) -> tuple[np.ndarray, np.ndarray]:
  """The legacy per-snippet errors: for every start i, chain ``track_length - 1`` relative poses into a snippet
  of ``track_length`` positions, align the first positions, fit one scale by least squares, and take
  ``sqrt(sum |s p - g|^2) / track_length`` (the SfMLearner formula); also the mean rotation error of the
  snippet's poses (radians). Snippets start at ``0 .. N - 1`` and are shorter at the end, as in
  AF-SfMLearner's ``evaluate_pose.py``.

  Returns (ate [N], rotation error [N]).
  """
  gt_relative, pred_relative = np.asarray(gt_relative), np.asarray(pred_relative)
  if gt_relative.shape != pred_relative.shape or gt_relative.shape[1:] != (4, 4):
    raise ValueError(f"gt {gt_relative.shape} and predicted {pred_relative.shape} relative poses must both be "
                     "[N, 4, 4]")
  ates, res = [], []
  for i in range(len(gt_relative)):
    gt = accumulate(gt_relative[i:i + track_length - 1])
    pred = accumulate(pred_relative[i:i + track_length - 1])
    gt_xyz, pred_xyz = gt[:, :3, 3], pred[:, :3, 3]
    pred_xyz = pred_xyz + (gt_xyz[0] - pred_xyz[0])
    denominator = np.sum(pred_xyz ** 2)
    scale = np.sum(gt_xyz * pred_xyz) / denominator if denominator > 0 else 0.0
    ates.append(np.sqrt(np.sum((scale * pred_xyz - gt_xyz) ** 2)) / len(gt_xyz))
    res.append(np.mean([_rotation_angle(p[:3, :3] @ np.linalg.inv(g[:3, :3])) for g, p in zip(gt, pred)]))
  return np.array(ates), np.array(res)


def summarize_snippets(ates, res) -> dict:
  """Per-snippet errors -> {"ate_mean", "ate_std", "re_mean", "re_std", "num_snippets"}."""
  return {"ate_mean": float(np.mean(ates)), "ate_std": float(np.std(ates)), "re_mean": float(np.mean(res)),
          "re_std": float(np.std(res)), "num_snippets": len(ates)}


def snippet_ate(gt_relative, pred_relative, track_length: int = 5) -> dict:
  """The legacy 5-frame-snippet ATE (see :func:`snippet_errors`), summarised by :func:`summarize_snippets`."""
  return summarize_snippets(*snippet_errors(gt_relative, pred_relative, track_length))


def umeyama(source, target, with_scale: bool = True) -> tuple[float, np.ndarray, np.ndarray]:
  """Least-squares similarity (s, R, t) with ``target ~ s R source + t`` (Umeyama 1991); source/target [N, 3]."""
  source, target = np.asarray(source, np.float64), np.asarray(target, np.float64)
  mu_s, mu_t = source.mean(0), target.mean(0)
  xs, xt = source - mu_s, target - mu_t
  covariance = xt.T @ xs / len(source)
  u, d, vt = np.linalg.svd(covariance)
  sign = np.eye(3)
  if np.linalg.det(u) * np.linalg.det(vt) < 0:
    sign[2, 2] = -1.0
  rotation = u @ sign @ vt
  variance = np.mean(np.sum(xs ** 2, 1))
  scale = float(np.trace(np.diag(d) @ sign) / variance) if with_scale and variance > 0 else 1.0
  return scale, rotation, mu_t - scale * rotation @ mu_s


def align_sim3(gt_poses, pred_poses) -> np.ndarray:
  """Camera-to-world [N, 4, 4] predicted poses mapped by the Umeyama Sim(3) fit of their positions onto gt."""
  gt_poses, pred_poses = np.asarray(gt_poses, np.float64), np.asarray(pred_poses, np.float64)
  if gt_poses.shape != pred_poses.shape or gt_poses.shape[1:] != (4, 4) or len(gt_poses) < 3:
    raise ValueError(f"gt {gt_poses.shape} and predicted {pred_poses.shape} trajectories must both be [N, 4, 4] "
                     "with N >= 3")
  scale, rotation, translation = umeyama(pred_poses[:, :3, 3], gt_poses[:, :3, 3])
  aligned = pred_poses.copy()
  aligned[:, :3, :3] = rotation @ pred_poses[:, :3, :3]
  aligned[:, :3, 3] = scale * pred_poses[:, :3, 3] @ rotation.T + translation
  return aligned


def trajectory_errors(gt_poses, pred_poses, delta: int = 1) -> dict:
  """Full-trajectory scores after Sim(3) alignment (camera-to-world [N, 4, 4], same units as gt).

  ATE: RMSE of the aligned positions. RPE over ``delta`` frames: RMSE of the translation and mean angle
  (degrees) of ``inv(inv(G_i) G_{i+d}) @ inv(A_i) A_{i+d}``, A the aligned prediction (its scale fixed by the
  alignment).
  """
  gt_poses = np.asarray(gt_poses, np.float64)
  aligned = align_sim3(gt_poses, pred_poses)
  ate = np.sqrt(np.mean(np.sum((aligned[:, :3, 3] - gt_poses[:, :3, 3]) ** 2, 1)))
  gt_motion = np.linalg.inv(gt_poses[:-delta]) @ gt_poses[delta:]
  pred_motion = np.linalg.inv(aligned[:-delta]) @ aligned[delta:]
  error = np.linalg.inv(gt_motion) @ pred_motion
  rpe_t = np.sqrt(np.mean(np.sum(error[:, :3, 3] ** 2, 1)))
  rpe_r = np.degrees(np.mean([_rotation_angle(e[:3, :3]) for e in error]))
  return {"ate_rmse": float(ate), "rpe_trans_rmse": float(rpe_t), "rpe_rot_deg": float(rpe_r),
          "num_poses": len(gt_poses), "delta": delta}


def quaternion_from_rotation(rotation) -> np.ndarray:
  """3x3 rotation -> unit quaternion (qx, qy, qz, qw), qw >= 0."""
  m = np.asarray(rotation, np.float64)
  trace = np.trace(m)
  if trace > 0:
    s = 2.0 * np.sqrt(trace + 1.0)
    q = [(m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s, 0.25 * s]
  else:
    i = int(np.argmax(np.diag(m)))
    j, k = (i + 1) % 3, (i + 2) % 3
    s = 2.0 * np.sqrt(1.0 + m[i, i] - m[j, j] - m[k, k])
    q = [0.0, 0.0, 0.0, (m[k, j] - m[j, k]) / s]
    q[i] = 0.25 * s
    q[j] = (m[j, i] + m[i, j]) / s
    q[k] = (m[k, i] + m[i, k]) / s
  q = np.array(q)
  return q if q[3] >= 0 else -q


def write_tum(path, poses, timestamps=None) -> None:
  """Camera-to-world [N, 4, 4] -> TUM text lines ``timestamp tx ty tz qx qy qz qw`` (timestamps default 0..N-1)."""
  poses = np.asarray(poses, np.float64)
  timestamps = np.arange(len(poses), dtype=np.float64) if timestamps is None else np.asarray(timestamps)
  with open(path, "w") as f:
    f.write("# timestamp tx ty tz qx qy qz qw\n")
    for stamp, pose in zip(timestamps, poses):
      values = [*pose[:3, 3], *quaternion_from_rotation(pose[:3, :3])]
      f.write(f"{stamp:.6f} " + " ".join(f"{v:.9f}" for v in values) + "\n")
