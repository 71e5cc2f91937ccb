"""Input-pipeline throughput: training batches/s (batch 12, 256x320, frames [0, -1, 1], augmentation on) with 0,
1 and 2 worker processes, on synthetic-format data written to a temporary folder (random smooth textures).

  python benchmarks/data.py [--frames 48] [--batches 20] [--threads 4]
"""
import argparse
import json
import os
import tempfile
import time

import cv2
import numpy as np

from delightmono_jax.data import build_dataset
from delightmono_jax.data import pipeline
from delightmono_jax.data import splits


def write_dataset(root: str, frames: int, height: int, width: int) -> None:
  rng = np.random.default_rng(0)
  seq = os.path.join(root, "seq_000")
  os.makedirs(os.path.join(seq, "rgb"), exist_ok=True)
  for n in range(frames):
    coarse = rng.integers(0, 256, (height // 8, width // 8, 3), dtype=np.uint8)
    image = cv2.resize(coarse, (width, height), interpolation=cv2.INTER_CUBIC)
    image = np.clip(image + rng.normal(0, 4, image.shape), 0, 255).astype(np.uint8)
    cv2.imwrite(os.path.join(seq, "rgb", splits.synthetic_frame_name(n) + ".png"), image)
  with open(os.path.join(seq, "intrinsics.json"), "w") as f:
    json.dump({"fx": 0.8, "fy": 1.0, "cx": 0.5, "cy": 0.5, "width": width, "height": height}, f)
  splits.write_split(splits.split_path(root, "train"), [("seq_000", n, "l") for n in range(1, frames - 1)])


def measure(dataset, workers: int, batches: int, threads: int) -> float:
  it = pipeline.train_iterator(dataset, 12, seed=0, num_workers=workers, shard_by_process=False,
                               num_threads=threads)
  try:
    next(it)                                        # start-up (worker processes) excluded
    start = time.perf_counter()
    for _ in range(batches):
      next(it)
    return batches / (time.perf_counter() - start)
  finally:
    if hasattr(it, "close"):
      it.close()


def main():
  parser = argparse.ArgumentParser()
  parser.add_argument("--frames", type=int, default=48)
  parser.add_argument("--batches", type=int, default=20)
  parser.add_argument("--threads", type=int, default=4)
  args = parser.parse_args()
  with tempfile.TemporaryDirectory() as root:
    write_dataset(root, args.frames, 256, 320)
    dataset = build_dataset("synthetic", root, "train", 256, 320, (0, -1, 1), augment=True)
    print(f"data pipeline: batch 12 x 3 frames, 256x320, augment on, {args.threads} reader threads, "
          f"{os.cpu_count()} CPU(s)")
    for workers in (0, 1, 2):
      rate = measure(dataset, workers, args.batches, args.threads)
      print(f"  workers={workers}: {rate:.2f} batches/s ({rate * 12 * 3:.0f} frames/s)")


if __name__ == "__main__":
  main()
