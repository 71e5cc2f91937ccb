"""`delightmono evaluate`: score a checkpoint's depth, or saved predictions of any method, on a split under a named
protocol.

Prints the protocol, the frame counts, the scale ratios and a table (the paper's column order, 95% CIs), a flat-wall
reference, then the errors by illumination quartile (ground-truth illumination on synthetic data, image brightness
otherwise) and, on synthetic data, the decomposition scores. ``--out PREFIX`` writes PREFIX.json (everything) and
PREFIX.csv (the mean, the two CI bounds and one row per illumination quartile). With ground-truth poses (on by
default where the split has them, ``--pose`` / ``--no-pose``) it also scores the pose net on consecutive pairs
(:mod:`.trajectories`): the legacy 5-frame snippet ATE and the Sim(3)-aligned full-trajectory ATE/RPE, with TUM
trajectories under PREFIX_trajectories/.
``--flip-tta`` scores Monodepth2's flip post-processing of the disparity (:mod:`delightmono_jax.ops.flip_tta`).
A pixel outside the data's field of view never counts: the datasets give it a ground-truth depth of 0 (invalid).

``--pred-disps FILE.npy|DIR`` scores saved predictions instead of a checkpoint, as Monodepth2's
``--ext_disp_to_eval``: FILE.npy holds one prediction per frame of the split, in split order ([N, h, w] or
[N, h, w, 1]); DIR one .npy per frame, in sorted name order. They are disparities of any scale (``--pred-kind
disp``) or depths (``--pred-kind depth``, inverted); a value that is not finite and positive is an error. The dataset
kind comes from ``--dataset``, the protocol from ``--protocol`` or the dataset's; the frames are read at the
resolution of the first prediction (their brightness gives the strata on real data). No pose and no decomposition
is scored, and a checkpoint beside it is refused rather than half used.

The scoring is the library :mod:`delightmono_jax.eval.evaluate`; this module parses the arguments and prints.
"""
import argparse

from delightmono_jax.eval import inference, protocols
from delightmono_jax.eval.evaluate import (GROUND_TRUTH_DATASETS, PRED_KINDS, evaluate_model, evaluate_predictions,
                                           summary)


def add_arguments(parser: argparse.ArgumentParser) -> None:
  parser.add_argument("--checkpoint", help="training workdir or checkpoint directory: the model to score")
  parser.add_argument("--pred-disps", metavar="FILE.npy|DIR",
                      help="score saved predictions instead of a checkpoint: FILE.npy [N, h, w(, 1)] in split order, "
                           "or DIR of one .npy per frame whose sorted names follow the split order")
  parser.add_argument("--pred-kind", choices=PRED_KINDS,
                      help="what --pred-disps holds: disparities of any scale (default, as Monodepth2 saves them) or "
                           "depths")
  parser.add_argument("--flip-tta", action="store_true",
                      help="Monodepth2's post-processing: the disparity combined with that of the flipped image")
  parser.add_argument("--data", required=True, help="dataset root (folder: the frames, with depth/NAME.npy|.png)")
  parser.add_argument("--split", default="test",
                      help="split name: DATA/splits/{split}_files.txt (folder: every frame with a depth file)")
  parser.add_argument("--dataset", choices=GROUND_TRUTH_DATASETS,
                      help="default: the checkpoint config's (needed with --pred-disps)")
  parser.add_argument("--protocol", choices=sorted(protocols.PRESETS),
                      help="default: the checkpoint's data.protocol on its own dataset, else the dataset's "
                           "(scared_af / hamlyn_endodac / synthetic)")
  parser.add_argument("--scaling", choices=protocols.SCALINGS, help="override the protocol's scaling")
  parser.add_argument("--scale-scope", choices=protocols.SCALE_SCOPES, help="override the protocol's scale scope")
  parser.add_argument("--pose", action=argparse.BooleanOptionalAction, default=None,
                      help="score the pose net on consecutive pairs (default: when the split has ground-truth poses)")
  parser.add_argument("--batch-size", type=int, default=8)
  parser.add_argument("--out", help="FILE_PREFIX for FILE_PREFIX.json and FILE_PREFIX.csv")


def common_options(args) -> dict:
  """The command line's keyword arguments of both :func:`evaluate_model` and :func:`evaluate_predictions`."""
  return dict(data=args.data, split=args.split, dataset=args.dataset, protocol=args.protocol or "",
              scaling=args.scaling, scale_scope=args.scale_scope, batch_size=args.batch_size, out=args.out)


def evaluate(args, cfg, predictor: inference.InferenceFn, pose_predictor: inference.PoseFn | None = None) -> dict:
  """The command with the model given (tests and benchmarks inject one): :func:`evaluate_model` of ``args``, printed."""
  report = evaluate_model(cfg, predictor, pose_predictor, pose=args.pose, checkpoint=args.checkpoint,
                          flip_tta=args.flip_tta, **common_options(args))
  print(summary(report))
  return report


def run(args) -> int:
  if args.pred_disps:
    model_flags = [flag for flag, given in (("--checkpoint", args.checkpoint), ("--flip-tta", args.flip_tta),
                                             ("--pose", args.pose)) if given]
    if model_flags:
      raise ValueError(f"--pred-disps scores the saved predictions alone; {', '.join(model_flags)} would score a "
                       "model: give one or the other")
    print(summary(evaluate_predictions(args.pred_disps, pred_kind=args.pred_kind or "disp", **common_options(args))))
    return 0
  if args.pred_kind:
    raise ValueError(f"--pred-kind {args.pred_kind}: says what --pred-disps holds, but no --pred-disps was given")
  if not args.checkpoint:
    raise ValueError("nothing to score: give --checkpoint (a model) or --pred-disps (saved predictions)")
  cfg, predictor, pose_predictor = inference.load_predictors(args.checkpoint, flip_tta=args.flip_tta)
  evaluate(args, cfg, predictor, pose_predictor)
  return 0
