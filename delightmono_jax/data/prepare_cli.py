"""``delightmono prepare {scared,hamlyn,video}``: convert raw data into the layouts the datasets read."""
import argparse

from delightmono_jax.data import prepare, prepare_video


def add_arguments(parser: argparse.ArgumentParser) -> None:
  sub = parser.add_subparsers(dest="source", required=True, metavar="SOURCE")
  scared = sub.add_parser("scared", help="raw SCARED (dataset_N/keyframe_M/data/rgb.mp4) -> AF-SfMLearner layout")
  scared.add_argument("--raw", required=True, help="folder holding the raw dataset_N folders")
  scared.add_argument("--out", required=True)
  scared.add_argument("--splits", default=None,
                      help="folder with {train,val,test}_files.txt to use (e.g. AF-SfMLearner's splits/endovis); "
                           "default: generate them (test = AF-SfMLearner's test keyframes)")
  scared.add_argument("--test-keyframes", default=",".join(prepare.DEFAULT_SCARED_TEST),
                      help="comma-separated datasetN/keyframeM for the generated test split")
  scared.add_argument("--val-every", type=int, default=10, help="every N-th train frame goes to val (0: none)")
  hamlyn = sub.add_parser("hamlyn", help="rectified Hamlyn (rectifiedNN/image01, depth01, intrinsics.txt)")
  hamlyn.add_argument("--raw", required=True)
  hamlyn.add_argument("--out", required=True)
  hamlyn.add_argument("--test-sequences", default=None,
                      help="comma-separated rectifiedNN for the test split (default: all, as EndoDAC)")
  video = sub.add_parser("video", help="a video file -> a frame folder with its field of view and intrinsics")
  video.add_argument("--video", required=True)
  video.add_argument("--intrinsics",
                     help="intrinsics.json: normalised fx, fy, cx, cy and the width, height they were measured at")
  video.add_argument("--fov-deg", type=float,
                     help="without a calibration: the horizontal field of view in degrees across the imaged area "
                          "(square pixels, principal point at its centre assumed)")
  video.add_argument("--focal-px", type=float,
                     help="without a calibration: the focal length in pixels of the video's frames")
  video.add_argument("--out", required=True)
  video.add_argument("--every", type=int, default=1, help="keep every N-th frame")
  video.add_argument("--mask", help="the field of view as an image (white = imaged area, the video's size); "
                                    "default: estimated from the video (pixels that stay near black)")
  video.add_argument("--crop", action="store_true",
                     help="crop the frames (and K) to the field of view's bounding box")
  video.add_argument("--overwrite", action="store_true",
                     help="replace the images, mask.png and intrinsics.json of a non-empty --out (refused without)")
  for p in (scared, hamlyn, video):
    p.add_argument("--skip-bad", action="store_true",
                   help="skip unreadable or missing items (counted and reported) instead of stopping")


def run(args) -> int:
  if args.source == "scared":
    report = prepare.prepare_scared(args.raw, args.out, args.splits,
                                    tuple(k for k in args.test_keyframes.split(",") if k), args.val_every,
                                    args.skip_bad)
  elif args.source == "hamlyn":
    tests = tuple(args.test_sequences.split(",")) if args.test_sequences else None
    report = prepare.prepare_hamlyn(args.raw, args.out, tests, args.skip_bad)
  else:
    report = prepare_video.prepare_video(args.video, args.out, args.intrinsics, args.fov_deg, args.focal_px,
                                         args.every, args.mask, args.crop, args.skip_bad, args.overwrite)
  print(f"prepare {args.source}: {report.summary()} -> {args.out}")
  for note in report.notes:
    print(f"  {note}")
  for message in report.skipped:
    print(f"  skipped: {message}")
  return 0
