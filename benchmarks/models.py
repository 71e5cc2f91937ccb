"""Parameter counts of the four networks; depth-net forward time and memory at 256x320 (jit, eval mode).

    python benchmarks/models.py [--batch-sizes 1 12] [--repeats 5] [--dtype float32]

Times are the median of ``--repeats`` calls after one warm-up call (compilation excluded). Memory: XLA's
compiled memory analysis of the forward (arguments, outputs, temporaries) and the process's peak RSS.
"""
import argparse
import dataclasses
import functools
import resource
import time

import delightmono_jax  # noqa: F401  (XLA flags)
import jax
import jax.numpy as jnp
import numpy as np

from delightmono_jax import config, models

HEIGHT, WIDTH = 256, 320
_MIB = 2 ** 20


def parameter_counts(networks) -> dict[str, int]:
  inputs = {"depth": 3, "pose": 6, "reflectance": 3, "illumination": 3}
  counts = {}
  for group, channels in inputs.items():
    x = jax.ShapeDtypeStruct((1, HEIGHT, WIDTH, channels), jnp.float32)
    shapes = jax.eval_shape(functools.partial(getattr(networks, group).init, train=False), jax.random.key(0), x)
    counts[group] = sum(int(np.prod(leaf.shape)) for leaf in jax.tree.leaves(shapes["params"]))
  return counts


def time_depth_forward(net, batch_size: int, repeats: int) -> dict:
  images = jnp.asarray(np.random.default_rng(0).uniform(size=(batch_size, HEIGHT, WIDTH, 3)), jnp.float32)
  variables = jax.jit(functools.partial(net.init, train=False))(jax.random.key(0), images)
  forward = jax.jit(functools.partial(net.apply, train=False))
  compiled = forward.lower(variables, images).compile()
  memory = compiled.memory_analysis()
  jax.block_until_ready(compiled(variables, images))   # warm-up
  times = []
  for _ in range(repeats):
    start = time.perf_counter()
    jax.block_until_ready(compiled(variables, images))
    times.append(time.perf_counter() - start)
  return {"median_s": float(np.median(times)), "min_s": float(np.min(times)),
          "argument_mib": memory.argument_size_in_bytes / _MIB, "output_mib": memory.output_size_in_bytes / _MIB,
          "temp_mib": memory.temp_size_in_bytes / _MIB}


def main() -> None:
  parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  parser.add_argument("--batch-sizes", type=int, nargs="+", default=[1, 12])
  parser.add_argument("--repeats", type=int, default=5)
  parser.add_argument("--dtype", default="float32", choices=["float32", "bfloat16"])
  args = parser.parse_args()
  model_cfg = dataclasses.replace(config.ModelConfig(), dtype=args.dtype)
  networks = models.build_networks(model_cfg)
  print(f"devices: {jax.devices()}  dtype: {args.dtype}")
  for group, count in parameter_counts(networks).items():
    print(f"params {group:13s} {count:>12,d}")
  for batch_size in args.batch_sizes:
    r = time_depth_forward(networks.depth, batch_size, args.repeats)
    print(f"depth forward {HEIGHT}x{WIDTH} batch {batch_size:2d}: median {r['median_s'] * 1e3:8.1f} ms "
          f"(min {r['min_s'] * 1e3:.1f} ms, {batch_size / r['median_s']:.1f} images/s); compiled memory: "
          f"arguments {r['argument_mib']:.1f} MiB, outputs {r['output_mib']:.1f} MiB, temporaries "
          f"{r['temp_mib']:.1f} MiB")
  peak_mib = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
  print(f"peak RSS of this process: {peak_mib:.0f} MiB")


if __name__ == "__main__":
  main()
