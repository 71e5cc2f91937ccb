"""The cost of the enhancement baselines (``data.enhance``) per frame, next to the depth net's own, at 256x320.

    python -m benchmarks.enhance [--height 256] [--width 320] [--frames 8] [--reps 3]

Times, in alternating rounds (so that load from other processes hits every variant alike), the fastest of
``--reps`` calls of: CLAHE, LIME and SCI as ``data.enhance.Enhancer`` applies them (uint8 frames in and out; SCI with
random-initialised weights, its speed does not depend on them) on a batch of ``--frames`` synthetic frames, and
the depth net's inference (``eval.inference``, depth only, ResNet-18) on the same batch. Prints ms per frame and
each method's cost as a multiple of the depth net's.
"""
import argparse
import dataclasses
import pathlib
import tempfile

import delightmono_jax  # noqa: F401  (XLA flags before JAX initialises)
import jax
import numpy as np

from benchmarks.inference import best_times
from delightmono_jax import config, models
from delightmono_jax.data import build_dataset, enhance
from delightmono_jax.data.synthetic import render_dataset
from delightmono_jax.eval import inference
from delightmono_jax.models import sci
from delightmono_jax.train.enhancer import estimator_variables
from delightmono_jax.weights import enhancer_file


def frames(height: int, width: int, count: int, folder: pathlib.Path) -> np.ndarray:
  root = render_dataset(folder / "data", "laparoscopy", seed=0, sequences=3, frames=count + 2, height=height,
                        width=width, progress=False)
  dataset = build_dataset("synthetic", str(root), "train", height, width, frame_offsets=(0,))
  return np.stack([dataset.sample(i, uint8=True)["images"][0] for i in range(min(count, len(dataset)))])


def main() -> None:
  parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
  parser.add_argument("--height", type=int, default=256)
  parser.add_argument("--width", type=int, default=320)
  parser.add_argument("--frames", type=int, default=8)
  parser.add_argument("--reps", type=int, default=3)
  args = parser.parse_args()
  with tempfile.TemporaryDirectory() as tmp:
    batch = frames(args.height, args.width, args.frames, pathlib.Path(tmp))
    weights = pathlib.Path(tmp) / "sci.npz"
    enhancer_file.save(weights, estimator_variables(sci.init_sci(0, args.height, args.width)), {"benchmark": True})
    data = dataclasses.replace(config.DataConfig(), height=args.height, width=args.width, sci_weights=str(weights))
    cfg = dataclasses.replace(config.Config(), data=data)
    variables = models.init_variables(models.build_networks(cfg.model), jax.random.key(0), args.height, args.width)
    depth = inference.make_predictor(cfg, variables, outputs=("depth",))
    variants = {method: (lambda e=enhance.from_config(dataclasses.replace(data, enhance=method)): e(batch))
                for method in ("clahe", "lime", "sci")}
    variants["depth net (ResNet-18)"] = lambda: depth(batch)
    times = best_times(variants, args.reps)
  n = len(batch)
  print(f"{args.height}x{args.width}, batch of {n} frames, fastest of {args.reps} alternating rounds; "
        f"{jax.devices()[0].device_kind}")
  reference = times["depth net (ResNet-18)"]
  for name, seconds in times.items():
    print(f"  {name:24s} {1e3 * seconds / n:9.2f} ms/frame   {seconds / reference:7.3f}x the depth net")


if __name__ == "__main__":
  main()
