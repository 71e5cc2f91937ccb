"""Inference speed: the model call of `predict` at 256x320, its FLOPs, and `predict` end to end on a video.

    python benchmarks/inference.py [--batches 1 16] [--reps 3] [--video-frames 32] [--video-batch 16]

Two variants side by side, timed in alternation so that load from other processes affects both alike: the full
call (depth, reflectance and illumination nets and the light field: `predict --outputs depth,reflectance,
illumination`) and depth alone (`predict`'s default, the depth net only). Prints, per batch size and variant,
frames/s of the jitted model call, the FLOPs per frame from XLA's cost analysis, the achieved FLOP/s next to this
machine's f32 matmul throughput (2048x2048, measured in the same run), the depth-only / full ratio, and the
end-to-end frames/s of `eval.predict.predict` on a synthetic mp4 at the model's resolution (decode, field-of-view
estimate, model, writing every per-frame file and the montage; no .ply).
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
from delightmono_jax.eval import inference, predict

_CACHE = pathlib.Path(__file__).resolve().parent.parent / ".cache" / "jax_compilation"
jax.config.update("jax_compilation_cache_dir", os.environ.get("JAX_COMPILATION_CACHE_DIR", str(_CACHE)))


VARIANTS = {"full": inference.OUTPUTS, "depth only": ("depth",)}
PREDICT_OUTPUTS = {"full": "depth,reflectance,illumination", "depth only": "depth"}


def best_time(fn, reps: int) -> float:
  return best_times({"fn": fn}, reps)["fn"]


def best_times(fns: dict, reps: int) -> dict:
  """The fastest of ``reps`` calls of each function, after one warm-up (and compiling) call each; the functions
  take turns, so that a change of load hits them all."""
  for fn in fns.values():
    fn()
  times = {name: [] for name in fns}
  for _ in range(reps):
    for name, fn in fns.items():
      start = time.perf_counter()
      fn()
      times[name].append(time.perf_counter() - start)
  return {name: min(values) for name, values in times.items()}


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
  applies = {name: inference.inference_fn(networks, cfg.model, outputs)
             for name, outputs in VARIANTS.items()}
  print(f"jax {jax.__version__}, backend {jax.default_backend()}, {jax.device_count()} device(s), "
        f"{os.cpu_count()} CPU(s); model {cfg.name} at {args.height}x{args.width}")
  peak = matmul_flops_per_s()
  print(f"f32 matmul 2048x2048: {peak / 1e9:.1f} GFLOP/s")
  for batch in args.batches:
    images = np.random.default_rng(batch).integers(0, 256, (batch, args.height, args.width, 3), dtype=np.uint8)
    seconds = best_times({name: lambda apply=apply: jax.block_until_ready(apply(variables, images))
                          for name, apply in applies.items()}, args.reps)
    for name, apply in applies.items():
      cost = apply.lower(variables, images).compile().cost_analysis()
      flops = float((cost[0] if isinstance(cost, (list, tuple)) else cost)["flops"])
      print(f"batch {batch:2d}, {name:10s}: {batch / seconds[name]:6.2f} frames/s ({seconds[name] * 1e3:.0f} ms/call), "
            f"{flops / batch / 1e9:.2f} GFLOP/frame, {flops / seconds[name] / 1e9:.1f} GFLOP/s = "
            f"{100 * flops / seconds[name] / peak:.0f}% of matmul")
    print(f"batch {batch:2d}: depth only / full = {seconds['full'] / seconds['depth only']:.2f}x the frames/s")

  batch = args.video_batch
  predictors = {name: inference.make_predictor(cfg, variables, outputs=outputs) for name, outputs in VARIANTS.items()}
  frames = np.zeros((batch, args.height, args.width, 3), np.uint8)
  model_rates = {name: batch / t for name, t in best_times({name: lambda p=p: p(frames) for name, p in
                                                            predictors.items()}, args.reps).items()}
  with tempfile.TemporaryDirectory() as tmp:
    video = pathlib.Path(tmp) / "clip.mp4"
    write_video(video, args.video_frames, args.height, args.width)
    seconds = {}
    for name, predictor in predictors.items():     # compiled already: the model calls above had this shape
      start = time.perf_counter()
      plan = predict.plan(str(video), outputs=PREDICT_OUTPUTS[name].split(","), batch_size=batch)
      predict.predict(cfg, predictor, plan, str(pathlib.Path(tmp) / f"out_{len(seconds)}"))
      seconds[name] = time.perf_counter() - start
  for name in VARIANTS:
    rate = args.video_frames / seconds[name]
    print(f"predict end to end, {name:10s} ({args.video_frames} frames, batch {batch}, decode + field of view + model "
          f"+ write): {rate:.2f} frames/s; model call alone (predict's, with transfer) {model_rates[name]:.2f} "
          f"frames/s ({100 * rate / model_rates[name]:.0f}%)")
  print(f"predict end to end: depth only / full = {seconds['full'] / seconds['depth only']:.2f}x the frames/s")


if __name__ == "__main__":
  main()
