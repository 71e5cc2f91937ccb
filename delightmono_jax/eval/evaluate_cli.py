"""`delightmono evaluate`: score a checkpoint's depth on a split under a named protocol.

Prints the protocol, the frame counts, the scale ratios and a table (the paper's column order, 95% CIs), then the
errors by illumination quartile (ground-truth illumination on synthetic data, image brightness otherwise) and, on
synthetic data, the decomposition scores. ``--out PREFIX`` writes PREFIX.json (everything) and PREFIX.csv
(one row per line of the table). With ground-truth poses (on by default where the split has them, ``--pose`` /
``--no-pose``) it also scores the pose net on consecutive pairs (:mod:`.trajectories`): the legacy 5-frame
snippet ATE and the Sim(3)-aligned full-trajectory ATE/RPE, with TUM trajectories under PREFIX_trajectories/.
A pixel outside the data's field of view never counts: the datasets give it a ground-truth depth of 0 (invalid).
"""
import argparse
import sys

import numpy as np

from delightmono_jax.data import build_dataset, pipeline
from delightmono_jax.eval import decomposition, depth_eval, export, inference, protocols, stratified, trajectories

GROUND_TRUTH_DATASETS = ("folder", "hamlyn", "scared", "synthetic")


def add_arguments(parser: argparse.ArgumentParser) -> None:
  parser.add_argument("--checkpoint", required=True, help="training workdir or checkpoint directory")
  parser.add_argument("--data", required=True, help="dataset root (folder: the frames, with depth/NAME.npy|.png)")
  parser.add_argument("--split", default="test",
                      help="split name: DATA/splits/{split}_files.txt (folder: every frame with a depth file)")
  parser.add_argument("--dataset", choices=GROUND_TRUTH_DATASETS, help="default: the checkpoint config's")
  parser.add_argument("--protocol", choices=sorted(protocols.PRESETS),
                      help="default: the checkpoint's data.protocol on its own dataset, else the dataset's "
                           "(scared_af / hamlyn_endodac / synthetic)")
  parser.add_argument("--scaling", choices=protocols.SCALINGS, help="override the protocol's scaling")
  parser.add_argument("--scale-scope", choices=protocols.SCALE_SCOPES, help="override the protocol's scale scope")
  parser.add_argument("--pose", action=argparse.BooleanOptionalAction, default=None,
                      help="score the pose net on consecutive pairs (default: when the split has ground-truth poses)")
  parser.add_argument("--batch-size", type=int, default=8)
  parser.add_argument("--out", help="FILE_PREFIX for FILE_PREFIX.json and FILE_PREFIX.csv")


def choose_protocol(args, cfg, dataset_kind: str) -> protocols.Protocol:
  """``--protocol``, else the one the model was trained and validated with when it is scored on its own dataset,
  else the dataset's."""
  overrides = {k: v for k, v in (("scaling", args.scaling), ("scale_scope", args.scale_scope)) if v}
  trained_with = cfg.data.protocol if dataset_kind == cfg.data.dataset else ""
  return protocols.protocol_for(dataset_kind, args.protocol or trained_with, **overrides)


def collect(dataset, predictor: inference.InferenceFn, batch_size: int) -> dict:
  """Runs the model over the dataset -> lists per frame (gt depth, disparity, sequence, illumination value, and
  where the data has them albedo/illumination maps with the predicted reflectance and light field)."""
  frames = {"gt": [], "disp": [], "sequence": [], "strata": [], "reflectance": [], "albedo": [], "light": [],
            "illumination": []}
  for batch in pipeline.eval_batches(dataset, batch_size):
    images = batch["images"][:, 0]
    outputs = predictor(images)
    for i in np.flatnonzero(batch["mask"]):
      gt = batch["depth_gt"][i]
      frames["gt"].append(gt)
      frames["disp"].append(outputs["disp"][i])
      frames["sequence"].append(dataset.samples[int(batch["index"][i])].sequence)
      if "illumination_gt" in batch:
        frames["strata"].append(batch["illumination_gt"][i])
      else:
        frames["strata"].append(stratified.brightness(images[i] / 255.0))
      if "albedo_gt" in batch and "illumination_gt" in batch:
        frames["reflectance"].append(outputs["reflectance"][i])
        frames["albedo"].append(batch["albedo_gt"][i])
        frames["light"].append(outputs["light"][i])
        frames["illumination"].append(batch["illumination_gt"][i])
  return frames


def evaluate(args, cfg, predictor: inference.InferenceFn, pose_predictor: inference.PoseFn | None = None) -> dict:
  """The run behind ``run`` with the model given (tests inject one); returns the report it prints and saves.
  Without ``pose_predictor`` the pose is scored only if ``--pose`` asks for it (then it is an error)."""
  kind = args.dataset or cfg.data.dataset
  if kind not in GROUND_TRUTH_DATASETS:
    raise ValueError(f"--dataset {kind!r}: evaluation needs ground truth; expected one of {GROUND_TRUTH_DATASETS}")
  protocol = choose_protocol(args, cfg, kind)
  dataset = build_dataset(kind, args.data, args.split, cfg.data.height, cfg.data.width, frame_offsets=(0,),
                          augment=False, ground_truth=True)
  if "depth_gt" not in dataset.sample(0):
    raise ValueError(f"split {args.split!r} of {args.data!r} has no ground-truth depth (expected "
                     f"{dataset.ground_truth_file(dataset.samples[0])})")
  print(f"evaluating {len(dataset)} frames of split {args.split!r} of {args.data} ({kind}, protocol "
        f"{protocol.name})", file=sys.stderr, flush=True)
  frames = collect(dataset, predictor, args.batch_size)
  result = depth_eval.evaluate_depth(frames["gt"], frames["disp"], protocol, frames["sequence"])
  strata = stratified.stratified_errors(frames["gt"], frames["disp"], frames["strata"], protocol,
                                        sequences=frames["sequence"])
  strata["source"] = "illumination_gt" if kind == "synthetic" else "image brightness (mean RGB)"
  report = {"checkpoint": args.checkpoint, "data": args.data, "split": args.split, "dataset": kind,
            "config": cfg.name, "depth": result.to_dict(), "illumination_strata": strata}
  if frames["albedo"]:
    report["decomposition"] = decomposition.decomposition_scores(frames["reflectance"], frames["albedo"],
                                                                 frames["light"], frames["illumination"])
  print(result.table())
  if protocol.scaling == "median":
    report["flat_wall"] = flat_wall_reference(frames, protocol, result)
  print(f"by illumination quartile ({strata['source']}):")
  for b, entry in enumerate(strata["bins"]):
    if "metrics" in entry:
      print(f"  q{b + 1} [{entry['range'][0]:.3g}, {entry['range'][1]:.3g}] "
            + " ".join(f"{n}={entry['metrics'][n]:.4f}" for n in ("abs_rel", "rmse", "a1")))
  if "decomposition" in report:
    print("decomposition: " + ", ".join(f"{k}={v:.4f}" for k, v in report["decomposition"].items()
                                        if k != "num_frames"))
  runs = pose_runs(args, cfg, kind, dataset, pose_predictor)
  if runs:
    report["pose"] = trajectories.score_runs(runs)
    print_pose(report["pose"])
  if args.out:
    if runs:
      report["pose"]["tum_files"] = trajectories.write_trajectories(f"{args.out}_trajectories", runs)
    write_reports(args.out, report, result)
  return report


def flat_wall_reference(frames: dict, protocol: protocols.Protocol, result: depth_eval.DepthResult) -> dict:
  """The same frames scored for a flat wall (a constant disparity, so the protocol's median scaling puts it at
  the median ground-truth depth): the floor that a depth net must beat to have learnt any shape. Printed."""
  flat = depth_eval.evaluate_depth(frames["gt"], [np.ones(np.shape(d), np.float32) for d in frames["disp"]],
                                   protocol, frames["sequence"])
  times = (f", {result.metrics['abs_rel'] / flat.metrics['abs_rel']:.2f} x the wall's" if flat.metrics["abs_rel"]
           else "; the ground truth is flat")
  print(f"reference, a flat wall at the median depth: abs_rel {flat.metrics['abs_rel']:.4f} (this model "
        f"{result.metrics['abs_rel']:.4f}{times})")
  return {"metrics": flat.metrics, "ci95": {k: list(v) for k, v in flat.ci95.items()}}


def pose_runs(args, cfg, kind: str, dataset, pose_predictor) -> list:
  """The pose pass when ``--pose`` (or, by default, the split's ground-truth poses) asks for it; else []."""
  has_poses = "pose_gt" in dataset.sample(0)
  if args.pose is False or (args.pose is None and (not has_poses or pose_predictor is None)):
    return []
  if not has_poses:
    raise ValueError(f"--pose: split {args.split!r} of {args.data} has no ground-truth poses (poses.npy per "
                     "sequence); run without --pose")
  if pose_predictor is None:
    raise ValueError("--pose: no pose predictor was given")
  pairs = trajectories.pair_dataset(kind, args.data, args.split, cfg.data.height, cfg.data.width)
  return trajectories.collect_runs(pairs, pose_predictor, args.batch_size)


def print_pose(pose: dict) -> None:
  snippet = pose["snippet"]
  print(f"pose ({pose['num_pairs']} pairs, {pose['units']}): {snippet['track_length']}-frame snippet ATE "
        f"{snippet['ate_mean']:.4g} +- {snippet['ate_std']:.4g}, RE {snippet['re_mean']:.4g} rad "
        f"({snippet['num_snippets']} snippets)")
  if "trajectory_mean" in pose:
    mean = pose["trajectory_mean"]
    print(f"  Sim(3)-aligned over {len(pose['trajectories'])} trajectories: ATE rmse {mean['ate_rmse']:.4g}, "
          f"RPE trans rmse {mean['rpe_trans_rmse']:.4g}, rot {mean['rpe_rot_deg']:.4g} deg")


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


def run(args) -> int:
  cfg, predictor, pose_predictor = inference.load_predictors(args.checkpoint)
  evaluate(args, cfg, predictor, pose_predictor)
  return 0
