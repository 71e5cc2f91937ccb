"""`delightmono export`: a trained model for use without this package's training code.

``--format jax`` (default): the depth net serialised with ``jax.export`` beside its weights and a run.py that needs
only jax and numpy (:mod:`.jax_export`). ``--format monodepth2``: the depth and pose nets in Monodepth2's PyTorch
layout, ``encoder.pth``, ``depth.pth``, ``pose_encoder.pth``, ``pose.pth`` (needs torch), which Monodepth2's own
scripts load and ``delightmono import-weights --monodepth2-dir`` reads back.
"""
import argparse
import pathlib
import sys

from delightmono_jax.eval import jax_export
from delightmono_jax.train.checkpoint import restore_for_inference
from delightmono_jax.weights.checkpoint import check_new_directory, staged_directory
from delightmono_jax.weights.files import save_torch_state_dict
from delightmono_jax.weights.monodepth2 import depth_net_to_monodepth2, pose_net_to_monodepth2

FORMATS = ("jax", "monodepth2")


def add_arguments(parser: argparse.ArgumentParser) -> None:
  parser.add_argument("--checkpoint", required=True, help="training workdir or checkpoint directory")
  parser.add_argument("--out", required=True, help="new directory for the exported files")
  parser.add_argument("--format", choices=FORMATS, default="jax",
                      help="jax: jax.export program + weights + run.py; monodepth2: Monodepth2's four .pth files")
  parser.add_argument("--platforms", default=",".join(jax_export.PLATFORMS),
                      help="--format jax: the platforms the program is lowered for, comma-separated")


def export_monodepth2(cfg, variables, out) -> list[pathlib.Path]:
  """Writes Monodepth2's four files into the new directory ``out`` -> their paths."""
  if cfg.model.depth_backbone != "resnet":
    raise ValueError(f"--format monodepth2: the model's depth net is "
                     f"model.depth_backbone={cfg.model.depth_backbone!r}; "
                     "Monodepth2's files hold a ResNet one (export it with --format jax)")
  if tuple(cfg.model.scales) != (0, 1, 2, 3):
    raise ValueError(f"--format monodepth2: model.scales {cfg.model.scales}, but Monodepth2's depth decoder has "
                     "scales (0, 1, 2, 3)")
  out = check_new_directory(out, "--out")
  files = {**depth_net_to_monodepth2(variables["depth"], cfg.data.height, cfg.data.width),
           **pose_net_to_monodepth2(variables["pose"])}
  with staged_directory(out) as staging:
    for stem, state_dict in files.items():
      save_torch_state_dict(staging / f"{stem}.pth", state_dict)
  return [out / f"{stem}.pth" for stem in files]


def run(args) -> int:
  cfg, variables = restore_for_inference(args.checkpoint)
  if cfg.data.enhance != "none":
    print(f"note: this model was trained on frames enhanced by data.enhance={cfg.data.enhance!r}, which the exported "
          "files do not include: enhance its input frames the same way (delightmono_jax.data.enhance)",
          file=sys.stderr)
  if args.format == "monodepth2":
    paths = export_monodepth2(cfg, variables, args.out)
    print(f"wrote {', '.join(str(p) for p in paths)} (Monodepth2 layout, ResNet-{cfg.model.depth_layers} depth, "
          f"{cfg.data.height}x{cfg.data.width})")
    return 0
  platforms = tuple(p.strip() for p in args.platforms.split(",") if p.strip())
  out = jax_export.export_depth(cfg, variables, args.out, platforms, source=str(args.checkpoint))
  print(f"wrote {out}: depth.jax ({', '.join(platforms)}), weights.npz, metadata.json, run.py; run it with\n"
        f"  python {out / 'run.py'} frames.npy depth.npy   # frames uint8 [N, {cfg.data.height}, {cfg.data.width}, 3]")
  return 0
