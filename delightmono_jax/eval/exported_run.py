"""Depth maps from a model exported by ``delightmono export``; needs only jax and numpy.

  python run.py frames.npy depth.npy [--batch-size 8]

frames.npy: uint8 [N, H, W, 3] RGB at the model's resolution (metadata.json); depth.npy: float32 [N, H, W], in the
model's units (self-supervised: up to scale). This file is copied beside the exported program as run.py.
"""
import argparse
import json
import pathlib
import sys

import numpy as np

PROGRAM, WEIGHTS, METADATA = "depth.jax", "weights.npz", "metadata.json"


def weight_name(index: int) -> str:
  return f"w{index:04d}"


def load(folder):
  """-> (``depth(frames uint8 [n, H, W, 3]) -> float32 [n, H, W]``, the metadata) of an exported folder."""
  import jax
  from jax import export
  folder = pathlib.Path(folder)
  metadata = json.loads((folder / METADATA).read_text())
  program = export.deserialize(bytearray((folder / PROGRAM).read_bytes()))
  with np.load(folder / WEIGHTS, allow_pickle=False) as data:
    weights = [data[weight_name(i)] for i in range(metadata["num_weights"])]
  call = jax.jit(program.call)
  return lambda frames: np.asarray(call(weights, frames)), metadata


def check_frames(frames: np.ndarray, metadata: dict, name: str) -> None:
  expected = (metadata["height"], metadata["width"], 3)
  if frames.dtype != np.uint8 or frames.ndim != 4 or frames.shape[1:] != expected or not len(frames):
    raise ValueError(f"{name}: got {frames.dtype} {list(frames.shape)}, expected uint8 [N, {expected[0]}, "
                     f"{expected[1]}, 3] (N >= 1; resize the frames to the model's resolution first)")


def predict(depth, frames: np.ndarray, batch_size: int) -> np.ndarray:
  """Runs in batches of ``batch_size`` (the last one padded, so that one compiled program serves every call)."""
  out = []
  for start in range(0, len(frames), batch_size):
    chunk = frames[start:start + batch_size]
    padded = np.concatenate([chunk, np.repeat(chunk[-1:], batch_size - len(chunk), 0)])
    out.append(depth(padded)[:len(chunk)])
  return np.concatenate(out).astype(np.float32)


def main(argv=None) -> int:
  parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  parser.add_argument("frames", help="uint8 [N, H, W, 3] .npy at the model's resolution")
  parser.add_argument("depth", help="output .npy, float32 [N, H, W]")
  parser.add_argument("--batch-size", type=int, default=8)
  args = parser.parse_args(argv)
  depth, metadata = load(pathlib.Path(__file__).resolve().parent)
  try:
    frames = np.load(args.frames, allow_pickle=False)
    if not isinstance(frames, np.ndarray):
      raise ValueError(f"{args.frames}: an archive of arrays, expected one uint8 array in a .npy file")
    check_frames(frames, metadata, args.frames)
  except (OSError, ValueError) as error:
    parser.exit(2, f"run.py: error: {error}\n")
  np.save(args.depth, predict(depth, frames, max(1, args.batch_size)))
  print(f"wrote {args.depth}: depth of {len(frames)} frames", file=sys.stderr)
  return 0


if __name__ == "__main__":
  sys.exit(main())
