"""Pose evaluation on a split: the pose net on consecutive pairs ``[I_k, I_{k+1}]`` of every sequence, chained
into trajectories, scored against the ground-truth camera-to-world poses (:mod:`.pose_eval`), exported as TUM.

The listed frames k of a sequence (and camera side) whose indices are consecutive form one run; a run of n listed
frames gives n relative poses (pairs k, k+1) and a trajectory of the n + 1 frames k0 .. k0 + n. Positions are in
the ground truth's units (mm on the synthetic data).
"""
import dataclasses
import pathlib
import re

import numpy as np

from delightmono_jax.data import build_dataset, pipeline
from delightmono_jax.eval import inference, pose_eval

TRACK_LENGTH = 5


@dataclasses.dataclass
class Run:
  """``frames``: the consecutive listed frames k; ``gt_poses`` camera-to-world [n + 1, 4, 4] of frames
  k0 .. k0 + n; ``pred_relative`` [n, 4, 4], ``pred_relative[j]`` maps camera k0 + j + 1 into camera k0 + j."""
  sequence: str
  side: str
  frames: list
  gt_poses: np.ndarray
  pred_relative: np.ndarray

  @property
  def gt_relative(self) -> np.ndarray:
    return pose_eval.relative_from_absolute(self.gt_poses)

  @property
  def pred_poses(self) -> np.ndarray:
    """The chained prediction, camera-to-world, starting at the first ground-truth pose (the model's scale)."""
    return self.gt_poses[0] @ pose_eval.accumulate(self.pred_relative)

  @property
  def name(self) -> str:
    side = "" if self.side == "l" else f"_{self.side}"
    return f"{re.sub(r'[^A-Za-z0-9_.-]', '_', self.sequence)}{side}_{self.frames[0]:06d}"


def pair_dataset(kind: str, path: str, split: str, height: int, width: int):
  """The split with frame offsets (0, +1): item frames ``[I_k, I_{k+1}]`` and ``pose_gt`` [2, 4, 4]."""
  return build_dataset(kind, path, split, height, width, frame_offsets=(0, 1), augment=False, ground_truth=True)


def collect_runs(dataset, pose_predictor: inference.PoseFn, batch_size: int) -> list[Run]:
  """Predicts the relative pose of every pair of ``dataset`` (see :func:`pair_dataset`) -> runs, by sequence."""
  pairs_of = {}   # (sequence, side) -> {k: (pose_gt [2, 4, 4], predicted rel [4, 4])}
  for batch in pipeline.eval_batches(dataset, batch_size):
    if "pose_gt" not in batch:
      raise ValueError(f"{type(dataset).__name__} at {getattr(dataset, 'root', '?')}: the split has no "
                       "ground-truth poses (poses.npy per sequence); evaluate without --pose")
    pairs = np.concatenate([batch["images"][:, 0], batch["images"][:, 1]], axis=-1)
    relative = pose_predictor(pairs)
    for i in np.flatnonzero(batch["mask"]):
      sample = dataset.samples[int(batch["index"][i])]
      pairs_of.setdefault((sample.sequence, sample.side), {})[sample.frame] = (batch["pose_gt"][i], relative[i])
  runs = []
  for (sequence, side), by_frame in sorted(pairs_of.items()):
    frames = sorted(by_frame)
    breaks = [0] + [j for j in range(1, len(frames)) if frames[j] != frames[j - 1] + 1] + [len(frames)]
    for start, stop in zip(breaks[:-1], breaks[1:]):
      chunk = frames[start:stop]
      gt = [by_frame[k][0][0] for k in chunk] + [by_frame[chunk[-1]][0][1]]
      runs.append(Run(sequence, side, chunk, np.stack(gt).astype(np.float64),
                      np.stack([by_frame[k][1] for k in chunk]).astype(np.float64)))
  return runs


def score_runs(runs: list[Run], track_length: int = TRACK_LENGTH) -> dict:
  """-> {"snippet": legacy ATE over every run's snippets (pooled), "trajectories": Sim(3) ATE/RPE of each run
  with at least 3 poses, "trajectory_mean": their mean, "num_pairs"}."""
  errors = [pose_eval.snippet_errors(run.gt_relative, run.pred_relative, track_length) for run in runs]
  snippet = pose_eval.summarize_snippets(np.concatenate([e[0] for e in errors]),
                                         np.concatenate([e[1] for e in errors]))
  trajectories = [{"sequence": run.sequence, "side": run.side, "start": run.frames[0],
                   **pose_eval.trajectory_errors(run.gt_poses, run.pred_poses)}
                  for run in runs if len(run.frames) >= 2]
  report = {"snippet": {**snippet, "track_length": track_length}, "trajectories": trajectories,
            "num_pairs": sum(len(run.frames) for run in runs), "units": "ground-truth pose units"}
  if trajectories:
    report["trajectory_mean"] = {k: float(np.mean([t[k] for t in trajectories]))
                                 for k in ("ate_rmse", "rpe_trans_rmse", "rpe_rot_deg")}
  return report


def write_trajectories(directory, runs: list[Run]) -> list[str]:
  """TUM files per run, timestamps = frame indices: NAME_gt.tum, NAME_pred.tum (chained, the model's scale,
  from the first gt pose) and, for runs of 3 poses or more, NAME_pred_sim3.tum (aligned onto gt). -> paths."""
  directory = pathlib.Path(directory)
  directory.mkdir(parents=True, exist_ok=True)
  paths = []
  for run in runs:
    timestamps = np.arange(run.frames[0], run.frames[-1] + 2)
    trajectories = {"gt": run.gt_poses, "pred": run.pred_poses}
    if len(run.frames) >= 2:
      trajectories["pred_sim3"] = pose_eval.align_sim3(run.gt_poses, run.pred_poses)
    for kind, poses in trajectories.items():
      paths.append(str(directory / f"{run.name}_{kind}.tum"))
      pose_eval.write_tum(paths[-1], poses, timestamps)
  return paths
