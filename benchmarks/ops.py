"""Times the per-step ops on a [12, 256, 320, 3] batch: inverse_warp, its gradient, the full photometric loss.

Run: python benchmarks/ops.py [--batch 12 --height 256 --width 320]
"""
import argparse

import jax
import jax.numpy as jnp

from benchmarks.common import time_fn
from delightmono_jax.ops import geometry, losses


def main():
  parser = argparse.ArgumentParser(description=__doc__)
  parser.add_argument("--batch", type=int, default=12)
  parser.add_argument("--height", type=int, default=256)
  parser.add_argument("--width", type=int, default=320)
  parser.add_argument("--repeats", type=int, default=5)
  args = parser.parse_args()
  b, h, w = args.batch, args.height, args.width
  keys = jax.random.split(jax.random.PRNGKey(0), 4)
  target = jax.random.uniform(keys[0], (b, h, w, 3))
  sources = jax.random.uniform(keys[1], (2, b, h, w, 3))
  depth = jax.random.uniform(keys[2], (b, h, w, 1), minval=1.0, maxval=10.0)
  K = jnp.tile(jnp.array([[0.82 * w, 0, 0.5 * w], [0, 1.02 * h, 0.5 * h], [0, 0, 1.0]]), (b, 1, 1))
  T = geometry.transformation_from_parameters(jax.random.normal(keys[3], (2, b, 3)) * 0.01,
                                              jnp.full((2, b, 3), 0.02))

  # Every array is an argument: closed-over arrays would be constant-folded by XLA at compile time.
  warp = jax.jit(lambda s, d, t, k: geometry.inverse_warp(s, d, t, k)[0])
  warp_grad = jax.jit(jax.grad(lambda d, s, t, k: jnp.mean(geometry.inverse_warp(s, d, t, k)[0])))

  def photometric(d, tgt, srcs, t, k):
    warped = [geometry.inverse_warp(srcs[i], d, t[i], k)[0] for i in range(2)]
    errors = jnp.concatenate([losses.photometric_error(x, tgt) for x in warped], axis=-1)
    identity = jnp.concatenate([losses.photometric_error(srcs[i], tgt) for i in range(2)], axis=-1)
    return jnp.mean(losses.min_reprojection(errors, identity, jax.random.PRNGKey(1)))

  loss = jax.jit(photometric)
  loss_grad = jax.jit(jax.grad(photometric))
  print(f"device: {jax.devices()[0].device_kind}, batch [{b}, {h}, {w}, 3]")
  full = (depth, target, sources, T, K)
  for name, fn, fn_args in [("inverse_warp", warp, (sources[0], depth, T[0], K)),
                            ("inverse_warp gradient (wrt depth)", warp_grad, (depth, sources[0], T[0], K)),
                            ("photometric loss, 2 sources + automask", loss, full),
                            ("photometric loss gradient", loss_grad, full)]:
    seconds = time_fn(fn, *fn_args, repeats=args.repeats)
    print(f"{name:42s} {seconds * 1e3:9.1f} ms")


if __name__ == "__main__":
  main()
