"""`delightmono train-enhancer --method sci --data DIR --out FILE.npz`: SCI's illumination network trained on the
training split's frames (``train/enhancer.py``), then frozen for ``data.enhance=sci``."""
import argparse
import pathlib

import numpy as np

from delightmono_jax.data import build_dataset
from delightmono_jax.data.datasets import KINDS
from delightmono_jax.train.enhancer import train_sci
from delightmono_jax.weights import enhancer_file


def add_arguments(parser: argparse.ArgumentParser) -> None:
  parser.add_argument("--method", required=True, choices=("sci", "clahe", "lime"),
                      help="sci (clahe and lime have no parameters to learn)")
  parser.add_argument("--data", required=True, help="the dataset root whose training split's frames are used")
  parser.add_argument("--dataset", default="synthetic", choices=sorted(KINDS), help="the dataset kind")
  parser.add_argument("--out", required=True, help="the .npz file to write (data.sci_weights); never overwritten")
  parser.add_argument("--height", type=int, default=256, help="frames are resized to height x width")
  parser.add_argument("--width", type=int, default=320)
  parser.add_argument("--steps", type=int, default=1000)
  parser.add_argument("--batch-size", type=int, default=4)
  parser.add_argument("--lr", type=float, default=3e-4, help="SCI's learning rate")
  parser.add_argument("--seed", type=int, default=0)


def run(args) -> int:
  if args.method != "sci":
    raise ValueError(f"--method {args.method}: {args.method} has no parameters to learn; set data.enhance="
                     f"{args.method} in the config directly")
  out = pathlib.Path(args.out).expanduser().absolute()
  if out.suffix != ".npz":
    raise ValueError(f"--out {args.out!r}: expected a .npz path")
  if out.exists():
    raise FileExistsError(f"--out {str(out)!r} exists; choose a new path (an enhancer file is never overwritten)")
  if not out.parent.is_dir():
    raise FileNotFoundError(f"--out {str(out)!r}: the folder {str(out.parent)!r} does not exist")
  dataset = build_dataset(args.dataset, args.data, "train", args.height, args.width, frame_offsets=(0,),
                          ground_truth=False)
  variables, losses = train_sci(dataset, steps=args.steps, batch_size=args.batch_size, learning_rate=args.lr,
                                seed=args.seed)
  tail = float(np.mean(losses[-min(50, len(losses)):]))
  enhancer_file.save(out, variables, {
      "method": "sci", "data": str(pathlib.Path(args.data).absolute()), "dataset": args.dataset, "split": "train",
      "frames": len(dataset), "height": args.height, "width": args.width, "steps": args.steps,
      "batch_size": args.batch_size, "learning_rate": args.lr, "seed": args.seed, "loss_first": losses[0],
      "loss_last50": tail})
  print(f"wrote {out}: SCI trained {args.steps} steps on {len(dataset)} frames of {args.data} (loss {losses[0]:.4f} "
        f"-> {tail:.4f}, mean of the last 50); use it with data.enhance=sci data.sci_weights={out}")
  return 0
