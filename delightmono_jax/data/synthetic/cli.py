"""`delightmono synth`: render the built-in synthetic endoscope dataset."""
import argparse

from delightmono_jax.data.synthetic import presets, writer


def add_arguments(parser: argparse.ArgumentParser) -> None:
  parser.add_argument("--preset", default="laparoscopy", choices=sorted(presets.PRESETS))
  parser.add_argument("--out", required=True, help="output directory (must be empty unless --overwrite)")
  parser.add_argument("--sequences", type=int, help="number of sequences (default: the preset's)")
  parser.add_argument("--frames", type=int, help="frames per sequence")
  parser.add_argument("--height", type=int)
  parser.add_argument("--width", type=int)
  parser.add_argument("--seed", type=int, default=0)
  parser.add_argument("--split-margin", type=int, default=1,
                      help="split files list frames with this many neighbours on each side (3 for offsets +-3)")
  parser.add_argument("--no-specular", action="store_true", help="diffuse only (specular weight 0)")
  parser.add_argument("--no-noise", action="store_true", help="no shot or read noise")
  parser.add_argument("--overwrite", action="store_true", help="replace a previous dataset in --out")


def overrides_from_args(args) -> dict:
  overrides = {key: getattr(args, key) for key in ("sequences", "frames", "height", "width")
               if getattr(args, key) is not None}
  if args.no_specular:
    overrides["specular"] = 0.0
  if args.no_noise:
    overrides.update(shot_noise=0.0, read_noise=0.0)
  return overrides


def run(args) -> int:
  out = writer.render_dataset(args.out, args.preset, seed=args.seed, overwrite=args.overwrite, progress=True,
                              reuse=False, split_margin=args.split_margin,
                              **overrides_from_args(args))
  print(out)
  return 0
