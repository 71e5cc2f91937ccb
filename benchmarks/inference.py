"""Inference speed: the model call of `predict` at 256x320, its FLOPs, and `predict` end to end on a video.

    python benchmarks/inference.py [--batches 1 16] [--reps 3] [--video-frames 32] [--video-batch 16]

Prints, per batch size, frames/s of the jitted model call (depth + reflectance + illumination nets and the light
field, as `predict` runs it), the FLOPs per frame from XLA's cost analysis, the achieved FLOP/s next to this
machine's f32 matmul throughput (2048x2048, measured in the same run), and the end-to-end frames/s of
`predict_cli.predict` on a synthetic mp4 (decode + model + write of every per-frame file, no .ply).
Random-initialised weights: speed does not depend on the values.
"""
import argparse
import dataclasses
import os
import pathlib
import tempfile
import time

import delightmono_jax  # noqa: F401  (XLA flags before JAX initialises)
import cv2
import jax
import jax.numpy as jnp
import numpy as np

from delightmono_jax import config, models
from delightmono_jax.eval import inference, predict_cli

_CACHE = pathlib.Path(__file__).resolve().parent.parent / ".cache" / "jax_compilation"
jax.config.update("jax_compilation_cache_dir", os.environ.get("JAX_COMPILATION_CACHE_DIR", str(_CACHE)))


def best_time(fn, reps: int) -> float:
  fn()                                    # warm-up (and compile)
  times = []
  for _ in range(reps):
    start = time.perf_counter()
    fn()
    times.append(time.perf_counter() - start)
  return min(times)


def matmul_flops_per_s(n: int = 2048, reps: int = 5) -> float:
  a = jax.random.normal(jax.random.key(0), (n, n), jnp.float32)
  b = jax.random.normal(jax.random.key(1), (n, n), jnp.float32)
  matmul = jax.jit(jnp.matmul)
  return 2 * n ** 3 / best_time(lambda: matmul(a, b).block_until_ready(), reps)


def write_video(path, frames: int, height: int, width: int) -> None:
  writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), 10.0, (width, height))
  rng = np.random.default_rng(0)
  base = rng.integers(0, 256, (height, width, 3), dtype=np.uint8)
  for i in range(frames):
    writer.write(np.roll(base, 4 * i, axis=1))
  writer.release()


def main():
  parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  parser.add_argument("--height", type=int, default=256)
  parser.add_argument("--width", type=int, default=320)
  parser.add_argument("--batches", type=int, nargs="+", default=[1, 16])
  parser.add_argument("--reps", type=int, default=3)
  parser.add_argument("--video-frames", type=int, default=32)
  parser.add_argument("--video-batch", type=int, default=16)
  args = parser.parse_args()

  cfg = config.Config()
  cfg = config.resolve(dataclasses.replace(cfg, data=dataclasses.replace(cfg.data, height=args.height,
                                                                         width=args.width)))
  networks = models.build_networks(cfg.model)
  variables = jax.device_put(models.init_variables(networks, jax.random.key(0), args.height, args.width))
  apply = inference.inference_fn(networks, cfg.model, cfg.loss.center_range)
  print(f"jax {jax.__version__}, backend {jax.default_backend()}, {jax.device_count()} device(s), "
        f"{os.cpu_count()} CPU(s); model {cfg.name} at {args.height}x{args.width}")
  peak = matmul_flops_per_s()
  print(f"f32 matmul 2048x2048: {peak / 1e9:.1f} GFLOP/s")
  for batch in args.batches:
    images = np.random.default_rng(batch).integers(0, 256, (batch, args.height, args.width, 3), dtype=np.uint8)
    cost = apply.lower(variables, images).compile().cost_analysis()
    cost = cost[0] if isinstance(cost, (list, tuple)) else cost
    flops = float(cost["flops"])
    seconds = best_time(lambda: jax.block_until_ready(apply(variables, images)), args.reps)
    print(f"batch {batch:2d}: {batch / seconds:6.2f} frames/s ({seconds * 1e3:.0f} ms/call), "
          f"{flops / batch / 1e9:.2f} GFLOP/frame, {flops / seconds / 1e9:.1f} GFLOP/s = "
          f"{100 * flops / seconds / peak:.0f}% of matmul")

  predictor = inference.make_predictor(cfg, variables)
  batch = args.video_batch
  images = np.zeros((batch, args.height, args.width, 3), np.uint8)
  model_rate = batch / best_time(lambda: predictor(images), args.reps)
  with tempfile.TemporaryDirectory() as tmp:
    video = pathlib.Path(tmp) / "clip.mp4"
    write_video(video, args.video_frames, args.height, args.width)
    parser = argparse.ArgumentParser()
    predict_cli.add_arguments(parser)
    run_args = parser.parse_args(["--checkpoint", "benchmark", "--input", str(video), "--out",
                                  str(pathlib.Path(tmp) / "out"), "--batch-size", str(batch)])
    start = time.perf_counter()
    predict_cli.predict(run_args, cfg, predictor)
    seconds = time.perf_counter() - start
  rate = args.video_frames / seconds
  print(f"predict end to end ({args.video_frames} frames, batch {batch}, decode + model + write): "
        f"{rate:.2f} frames/s; model call alone (predict's, with transfer) {model_rate:.2f} frames/s "
        f"({100 * rate / model_rate:.0f}%)")


if __name__ == "__main__":
  main()
