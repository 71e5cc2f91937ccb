"""`delightmono predict`: run a checkpoint over a folder of frames or a video; the arguments of
:mod:`delightmono_jax.eval.predict` (what is written, and how), parsed and printed."""
import argparse

from delightmono_jax.eval import inference
from delightmono_jax.eval import predict as predict_lib


def add_arguments(parser: argparse.ArgumentParser) -> None:
  parser.add_argument("--checkpoint", required=True, help="training workdir or checkpoint directory")
  parser.add_argument("--input", required=True, help="folder of frames (png/jpg, one size) or a video file")
  parser.add_argument("--out", required=True, help="output folder (must not exist or be empty)")
  parser.add_argument("--intrinsics", help="intrinsics.json (default: INPUT/intrinsics.json, or beside the video)")
  parser.add_argument("--outputs", default="depth",
                      help="comma-separated, what to compute and write: depth, reflectance, illumination, ply "
                           "(point clouds, need intrinsics); default depth (the depth net alone)")
  parser.add_argument("--model-res", action="store_true",
                      help="write the maps at the model's resolution instead of the input's")
  parser.add_argument("--mask", default="auto",
                      help="field of view: auto (INPUT/mask.png, or beside a video, else estimated from the frames), "
                           "none (the whole frame), or an image file (white = imaged area, the frames' size)")
  parser.add_argument("--scale", default="none",
                      help="depth units: none (the model's own), median-gt (per frame median(gt)/median(pred), "
                           "needs --gt-depth), fixed=F (multiply by F)")
  parser.add_argument("--gt-depth", help="folder of NAME.npy (float depth, 0 = invalid) or NAME.png (uint16 / 256)")
  parser.add_argument("--video-out", action="store_true", help="also write montage.mp4")
  parser.add_argument("--batch-size", type=int, default=8)
  parser.add_argument("--fps", type=float, default=0.0, help="fps of the mp4 (default: the input video's, or 10)")
  parser.add_argument("--skip-bad", action="store_true",
                      help="leave out the frames that cannot be read (listed in predict.json) instead of failing")


def parse_outputs(text: str) -> tuple[str, ...]:
  """'depth,ply' -> the outputs in ``predict.OUTPUTS`` order; ply needs depth."""
  names = [n.strip() for n in text.split(",") if n.strip()]
  if not names or set(names) - set(predict_lib.OUTPUTS):
    raise ValueError(f"--outputs {text!r}: expected a comma-separated list of {', '.join(predict_lib.OUTPUTS)}")
  try:
    return predict_lib.check_outputs(names)
  except ValueError as e:
    raise ValueError(f"--outputs {text!r}: {e}") from None


def make_plan(args) -> predict_lib.Plan:
  return predict_lib.plan(args.input, outputs=parse_outputs(args.outputs), mask=args.mask, scale=args.scale,
                          gt_depth=args.gt_depth, intrinsics_file=args.intrinsics, batch_size=args.batch_size,
                          skip_bad=args.skip_bad)


def predict(args, cfg, predictor: inference.InferenceFn, plan: predict_lib.Plan | None = None) -> int:
  """The command with the model given (tests inject one built from ``models.init_variables``; it may compute more
  than ``--outputs`` asks for) and ``make_plan``'s plan if it was made already."""
  metadata = predict_lib.predict(cfg, predictor, plan or make_plan(args), args.out, model_res=args.model_res,
                                 video_out=args.video_out, fps=args.fps, checkpoint=args.checkpoint)
  skipped = f" ({len(metadata['skipped_frames'])} skipped: cannot be read)" if metadata["skipped_frames"] else ""
  print(f"wrote {metadata['num_frames']} frames to {args.out}{skipped}")
  return 0


def run(args) -> int:
  plan = make_plan(args)       # fail on bad input before spending time on the checkpoint
  cfg, predictor = inference.load_predictor(args.checkpoint, predict_lib.model_outputs(plan.outputs))
  return predict(args, cfg, predictor, plan)
