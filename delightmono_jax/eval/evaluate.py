"""Scoring a model, or saved predictions of any method, on a split under a named protocol: plain functions that
``delightmono evaluate``, the training loop's final evaluation and users' scripts call.

:func:`evaluate_model` (a model given as functions, ``inference.make_predictor``'s) and :func:`evaluate_predictions`
(Monodepth2's ``--ext_disp_to_eval`` convention) take keyword arguments and return the report; both run the same
scoring (:func:`score`) on per-frame lists (:func:`collect`). The report holds the depth metrics with 95% CIs, a
flat-wall reference, the errors by illumination quartile (ground-truth illumination on synthetic data, image
brightness otherwise), the decomposition scores on synthetic data and, where asked, the pose scores;
:func:`summary` formats it, :func:`write_reports` saves it. A pixel outside the data's field of view never counts:
the datasets give it a ground-truth depth of 0 (invalid).
"""
import os
import sys

import numpy as np

from delightmono_jax.data import build_dataset, image_io, pipeline
from delightmono_jax.eval import decomposition, depth_eval, export, inference, protocols, stratified, trajectories
from delightmono_jax.progress import Progress

GROUND_TRUTH_DATASETS = ("folder", "hamlyn", "scared", "synthetic")
PRED_KINDS = ("disp", "depth")


def open_split(kind: str, data: str, split: str, height: int, width: int, protocol: str = "", scaling=None,
               scale_scope=None, trained_with: str = ""):
  """-> (the split's frames with their ground truth, read at height x width; the protocol: ``protocol``, else
  ``trained_with``, else the dataset's, with the ``scaling``/``scale_scope`` overrides). Announces the run."""
  if kind not in GROUND_TRUTH_DATASETS:
    raise ValueError(f"--dataset {kind!r}: evaluation needs ground truth; expected one of {GROUND_TRUTH_DATASETS}")
  overrides = {k: v for k, v in (("scaling", scaling), ("scale_scope", scale_scope)) if v}
  chosen = protocols.protocol_for(kind, protocol or trained_with, **overrides)
  dataset = build_dataset(kind, data, split, height, width, frame_offsets=(0,), augment=False, ground_truth=True)
  if "depth_gt" not in dataset.sample(0):
    raise ValueError(f"split {split!r} of {data!r} has no ground-truth depth (expected "
                     f"{dataset.ground_truth_file(dataset.samples[0])})")
  print(f"evaluating {len(dataset)} frames of split {split!r} of {data} ({kind}, protocol {chosen.name})",
        file=sys.stderr, flush=True)
  return dataset, chosen


def collect(dataset, outputs_of, batch_size: int) -> dict:
  """The frames of ``dataset`` in order -> lists per frame (gt depth, disparity, sequence, illumination value, and
  where the data and the outputs have them albedo/illumination maps with the predicted reflectance and light field).
  ``outputs_of(batch)`` -> {"disp", optionally "reflectance" and "light"}, each indexable by the batch's items."""
  frames = {"gt": [], "disp": [], "sequence": [], "strata": [], "reflectance": [], "albedo": [], "light": [],
            "illumination": []}
  bar = Progress("evaluate", len(dataset), "frames")
  for batch in pipeline.eval_batches(dataset, batch_size):
    images = batch["images"][:, 0]
    outputs = outputs_of(batch)
    bar.advance(int(np.sum(batch["mask"])))
    for i in np.flatnonzero(batch["mask"]):
      frames["gt"].append(batch["depth_gt"][i])
      frames["disp"].append(outputs["disp"][i])
      frames["sequence"].append(dataset.samples[int(batch["index"][i])].sequence)
      if "illumination_gt" in batch:
        frames["strata"].append(batch["illumination_gt"][i])
      else:
        frames["strata"].append(stratified.brightness(images[i] / 255.0))
      if "albedo_gt" in batch and "illumination_gt" in batch and "reflectance" in outputs:
        frames["reflectance"].append(outputs["reflectance"][i])
        frames["albedo"].append(batch["albedo_gt"][i])
        frames["light"].append(outputs["light"][i])
        frames["illumination"].append(batch["illumination_gt"][i])
  bar.close()
  return frames


def score(frames: dict, protocol: protocols.Protocol, kind: str, header: dict, out: str | None = None,
          runs=()) -> dict:
  """Per-frame lists (:func:`collect`) -> the report (:func:`summary` prints it), with ``out`` saved
  (:func:`write_reports`, and the TUM files of the pose ``runs``): ``header`` (what was scored on which data), the
  depth scores, the flat-wall reference, the illumination strata, the decomposition where the frames have it and the
  pose where runs are given."""
  result = depth_eval.evaluate_depth(frames["gt"], frames["disp"], protocol, frames["sequence"])
  strata = stratified.stratified_errors(frames["gt"], frames["disp"], frames["strata"], protocol,
                                        sequences=frames["sequence"])
  strata["source"] = "illumination_gt" if kind == "synthetic" else "image brightness (mean RGB)"
  report = {**header, "depth": result.to_dict(), "illumination_strata": strata}
  if frames["albedo"]:
    report["decomposition"] = decomposition.decomposition_scores(frames["reflectance"], frames["albedo"],
                                                                 frames["light"], frames["illumination"])
  if protocol.scaling == "median":
    report["flat_wall"] = flat_wall_reference(frames, protocol)
  if runs:
    report["pose"] = trajectories.score_runs(runs)
  if out:
    if runs:
      report["pose"]["tum_files"] = trajectories.write_trajectories(f"{out}_trajectories", runs)
    write_reports(out, report, result)
  return report


def evaluate_model(cfg, predictor: inference.InferenceFn, pose_predictor: inference.PoseFn | None = None, *,
                   data: str, split: str = "test", dataset: str | None = None, protocol: str = "", scaling=None,
                   scale_scope=None, batch_size: int = 8, out: str | None = None, pose: bool | None = None,
                   checkpoint: str | None = None, flip_tta: bool = False) -> dict:
  """Scores a model on a split -> the report that :func:`score` prints and saves.

  Args:
    cfg: the model's config (its resolution; the dataset kind where ``dataset`` is not given).
    predictor, pose_predictor: ``inference.make_predictor`` / ``make_pose_predictor``'s functions.
    data, split: the dataset root and the split's name.
    dataset: the dataset kind (default ``cfg.data.dataset``).
    protocol: a preset's name; default: ``cfg.data.protocol`` on the config's own dataset, else the dataset's.
    scaling, scale_scope: override the protocol's.
    batch_size, out: the batch size; the report's file prefix (None: not saved).
    pose: score the pose (None: where the split has ground-truth poses and ``pose_predictor`` is given; True without
      either is an error).
    checkpoint, flip_tta: recorded in the report (``flip_tta``: whether ``predictor`` applies it).
  """
  kind = dataset or cfg.data.dataset
  frames_set, chosen = open_split(kind, data, split, cfg.data.height, cfg.data.width, protocol, scaling, scale_scope,
                                  trained_with=cfg.data.protocol if kind == cfg.data.dataset else "")
  frames = collect(frames_set, lambda batch: predictor(batch["images"][:, 0]), batch_size)
  runs = pose_runs(pose, pose_predictor, frames_set, kind, data, split, batch_size)
  header = {"checkpoint": checkpoint, "data": data, "split": split, "dataset": kind, "config": cfg.name,
            "flip_tta": flip_tta}
  return score(frames, chosen, kind, header, out, runs)


def read_predictions(path: str) -> tuple[list[np.ndarray], list[str]]:
  """FILE.npy [N, h, w(, 1)] or DIR of one .npy [h, w(, 1)] per frame (sorted names) -> (N arrays [h, w], the name
  of each: FILE[i] or DIR/NAME.npy)."""
  if os.path.isdir(path):
    files = sorted(name for name in os.listdir(path) if name.endswith(".npy"))
    if not files:
      raise ValueError(f"--pred-disps {path!r}: the folder holds no .npy file")
    names = [os.path.join(path, name) for name in files]
    arrays = [image_io.read_npy(name, "--pred-disps prediction") for name in names]
  elif path.endswith(".npy"):
    stacked = image_io.read_npy(path, "--pred-disps")
    if stacked.ndim not in (3, 4):
      raise ValueError(f"--pred-disps {path!r}: shape {stacked.shape}, expected [N, h, w] or [N, h, w, 1]")
    names, arrays = [f"{path}[{i}]" for i in range(len(stacked))], list(stacked)
  else:
    raise ValueError(f"--pred-disps {path!r}: expected a FILE.npy or a folder of .npy files")
  maps = []
  for array, name in zip(arrays, names):
    if array.ndim == 3 and array.shape[-1] == 1:
      array = array[..., 0]
    if array.ndim != 2:
      raise ValueError(f"{name}: shape {array.shape}, expected one prediction [h, w] or [h, w, 1]")
    maps.append(array)
  return maps, names


def to_disparities(maps, names, pred_kind: str) -> list[np.ndarray]:
  """Saved disparities as they are, depths inverted; ValueError naming the first map with a value that is not finite
  and positive."""
  disps = []
  for values, name in zip(maps, names):
    values = np.asarray(values, np.float32)
    bad = ~(np.isfinite(values) & (values > 0))
    if bad.any():
      raise ValueError(f"{name}: {int(bad.sum())} of {bad.size} values are not finite and positive (the first is "
                       f"{values[bad][0]}); a saved {pred_kind} must be")
    disps.append(1.0 / values if pred_kind == "depth" else values)
  return disps


def evaluate_predictions(path: str, *, data: str, dataset: str | None, split: str = "test", pred_kind: str = "disp",
                         protocol: str = "", scaling=None, scale_scope=None, batch_size: int = 8,
                         out: str | None = None) -> dict:
  """Scores saved predictions (:func:`read_predictions`; ``pred_kind`` "disp" or "depth") of the frames of a split
  in split order -> the report of :func:`score`, with "predictions" and "pred_kind" where a model's has its
  checkpoint; the arguments as :func:`evaluate_model`'s, ``dataset`` required, the protocol's default the
  dataset's."""
  if not dataset:
    raise ValueError(f"--pred-disps {path!r}: name the dataset kind (--dataset, one of "
                     f"{', '.join(GROUND_TRUTH_DATASETS)}); without a checkpoint no config gives it")
  if pred_kind not in PRED_KINDS:
    raise ValueError(f"--pred-kind {pred_kind!r}: expected one of {PRED_KINDS}")
  maps, names = read_predictions(path)
  frames_set, chosen = open_split(dataset, data, split, *maps[0].shape, protocol, scaling, scale_scope)
  if len(maps) != len(frames_set):
    raise ValueError(f"--pred-disps {path!r}: {len(maps)} predictions, but split {split!r} of {data} has "
                     f"{len(frames_set)} frames; expected one per frame, in split order")
  disps = to_disparities(maps, [f"{name} ({s.where()})" for name, s in zip(names, frames_set.samples)], pred_kind)
  frames = collect(frames_set, lambda batch: {"disp": [disps[j] for j in batch["index"]]}, batch_size)
  header = {"predictions": path, "pred_kind": pred_kind, "data": data, "split": split, "dataset": dataset}
  return score(frames, chosen, dataset, header, out)


def flat_wall_reference(frames: dict, protocol: protocols.Protocol) -> dict:
  """The same frames scored for a flat wall (a constant disparity, so the protocol's median scaling puts it at
  the median ground-truth depth): the floor that a depth net must beat to have learnt any shape."""
  flat = depth_eval.evaluate_depth(frames["gt"], [np.ones(np.shape(d), np.float32) for d in frames["disp"]],
                                   protocol, frames["sequence"])
  return {"metrics": flat.metrics, "ci95": {k: list(v) for k, v in flat.ci95.items()}}


def pose_runs(pose: bool | None, pose_predictor, dataset, kind: str, data: str, split: str, batch_size: int) -> list:
  """The pose pass over ``dataset``'s split when ``pose`` (or, by default, its ground-truth poses) asks for it;
  else []."""
  has_poses = "pose_gt" in dataset.sample(0)
  if pose is False or (pose is None and (not has_poses or pose_predictor is None)):
    return []
  if not has_poses:
    raise ValueError(f"--pose: split {split!r} of {data} has no ground-truth poses (poses.npy per sequence); run "
                     "without --pose")
  if pose_predictor is None:
    raise ValueError("--pose: no pose predictor was given")
  pairs = trajectories.pair_dataset(kind, data, split, dataset.height, dataset.width)
  return trajectories.collect_runs(pairs, pose_predictor, batch_size)


def write_reports(prefix: str, report: dict, result: depth_eval.DepthResult) -> None:
  """PREFIX.json (the whole report) and PREFIX.csv (mean, CI bounds, and one row per illumination bin)."""
  common = {"num_frames": result.num_frames, "protocol": result.protocol.name}
  rows = [dict(row="mean", **result.metrics, **common),
          dict(row="ci95_lo", **{k: v[0] for k, v in result.ci95.items()}, **common),
          dict(row="ci95_hi", **{k: v[1] for k, v in result.ci95.items()}, **common)]
  for b, entry in enumerate(report["illumination_strata"]["bins"]):
    if "metrics" in entry:
      rows.append(dict(row=f"illumination_q{b + 1}", **entry["metrics"], num_frames=entry["num_frames"],
                       protocol=result.protocol.name))
  export.write_json(f"{prefix}.json", report)
  export.write_metrics_csv(f"{prefix}.csv", rows, extra_columns=("num_frames", "protocol"))


def summary(report: dict) -> str:
  """The report of :func:`score` as the text ``delightmono evaluate`` prints: the depth table with its CIs, the
  flat-wall reference, the errors by illumination quartile, the decomposition and pose scores where present."""
  depth = report["depth"]
  lines = [depth_eval.depth_table(depth)]
  if "flat_wall" in report:
    wall, model = report["flat_wall"]["metrics"]["abs_rel"], depth["metrics"]["abs_rel"]
    times = f", {model / wall:.2f} x the wall's" if wall else "; the ground truth is flat"
    lines.append(f"reference, a flat wall at the median depth: abs_rel {wall:.4f} (this model {model:.4f}{times})")
  strata = report["illumination_strata"]
  lines.append(f"by illumination quartile ({strata['source']}):")
  for b, entry in enumerate(strata["bins"]):
    if "metrics" in entry:
      lines.append(f"  q{b + 1} [{entry['range'][0]:.3g}, {entry['range'][1]:.3g}] "
                   + " ".join(f"{n}={entry['metrics'][n]:.4f}" for n in ("abs_rel", "rmse", "a1")))
  if "decomposition" in report:
    lines.append("decomposition: " + ", ".join(f"{k}={v:.4f}" for k, v in report["decomposition"].items()
                                               if k != "num_frames"))
  if "pose" in report:
    pose = report["pose"]
    snippet = pose["snippet"]
    lines.append(f"pose ({pose['num_pairs']} pairs, {pose['units']}): {snippet['track_length']}-frame snippet ATE "
                 f"{snippet['ate_mean']:.4g} +- {snippet['ate_std']:.4g}, RE {snippet['re_mean']:.4g} rad "
                 f"({snippet['num_snippets']} snippets)")
    if "trajectory_mean" in pose:
      mean = pose["trajectory_mean"]
      lines.append(f"  Sim(3)-aligned over {len(pose['trajectories'])} trajectories: ATE rmse {mean['ate_rmse']:.4g}, "
                   f"RPE trans rmse {mean['rpe_trans_rmse']:.4g}, rot {mean['rpe_rot_deg']:.4g} deg")
  return "\n".join(lines)
