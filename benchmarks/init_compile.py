"""Compile time of the four networks' random initialisation, threefry (JAX's default PRNG) against rbg.

    python -m benchmarks.init_compile [--height 64] [--width 64]

For each PRNG implementation and group, traces and compiles ``jit(network.init)`` as ``models.init_variables`` does
(the persistent compilation cache off, so every compile is real) and prints the seconds. The tests draw their
weights with rbg for this reason (``tests/conftest.py``); the package keeps threefry.
"""
import argparse
import time

import delightmono_jax  # noqa: F401  (XLA flags before JAX initialises)
import jax
import jax.numpy as jnp

from delightmono_jax import config, models


def compile_seconds(network, key, inputs) -> tuple[float, float]:
  start = time.perf_counter()
  lowered = jax.jit(network.init, static_argnames="train").lower(key, inputs, train=False)
  traced = time.perf_counter()
  lowered.compile()
  return traced - start, time.perf_counter() - traced


def main(argv=None) -> None:
  parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  parser.add_argument("--height", type=int, default=64)
  parser.add_argument("--width", type=int, default=64)
  args = parser.parse_args(argv)
  jax.config.update("jax_enable_compilation_cache", False)
  networks = models.build_networks(config.ModelConfig())
  images = jnp.zeros((1, args.height, args.width, 3), jnp.float32)
  inputs = {"depth": images, "pose": jnp.concatenate([images, images], -1), "reflectance": images,
            "illumination": images}
  print(f"jit(init) of the default networks at {args.height}x{args.width}, seconds (trace, compile)")
  for impl in ("threefry2x32", "rbg"):
    total = 0.0
    for group in models.GROUPS:
      trace, compile_ = compile_seconds(getattr(networks, group), jax.random.key(0, impl=impl), inputs[group])
      total += trace + compile_
      print(f"  {impl:13s} {group:13s} {trace:6.1f} {compile_:7.1f}", flush=True)
    print(f"  {impl:13s} all groups    {total:14.1f}")


if __name__ == "__main__":
  main()
