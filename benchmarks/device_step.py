"""The train step on an accelerator: both configs in float32 and bfloat16, and how far bfloat16's losses stray.

Per config and compute dtype (``model.dtype``; parameters, BatchNorm statistics and the optimiser stay float32):
compile time, images/s (batch / median step time), XLA's memory analysis, the allocator's peak so far where the
backend reports one (GPU), XLA's FLOPs per step, the achieved FLOP/s and its fraction of this device's matmul rate
in that dtype, measured just before (model FLOP utilisation against a measured peak, not a datasheet's).

bfloat16 agreement: both dtypes start from the same weights and take their warmup and timed steps on the same
fixed batch; the largest relative difference of their losses over those steps is printed per config, against
``--tolerance`` (the run fails outside it).

  python -m benchmarks.device_step [--sizes 256x320] [--batch 12] [--steps 10] [--warmup 2]
                                   [--dtypes float32 bfloat16] [--tolerance 0.05]

``benchmarks/device_check.sh`` runs it on a GPU machine; ``--sizes 64x64 --batch 2`` runs the same code on CPU.
"""
import argparse
import statistics
import time

from benchmarks.common import time_fn  # first: XLA flags
import jax
import jax.numpy as jnp

from benchmarks.train_step import CONFIGS, JaxStep, parse_size
from delightmono_jax.models.layers import DTYPES

_MIB = 2 ** 20
# XLA:CPU compiles the real networks' initialisers in a minute with rbg and in about three with JAX's default
# threefry (benchmarks/init_compile.py); a benchmark needs random weights, not threefry's.
jax.config.update("jax_default_prng_impl", "rbg")


def matmul_rate(dtype: str, n: int) -> float:
  """FLOP/s of an ``n``-cubed matmul in ``dtype`` on the default device, measured now."""
  a = jax.random.normal(jax.random.key(0), (n, n), jnp.float32).astype(dtype)
  b = jax.random.normal(jax.random.key(1), (n, n), jnp.float32).astype(dtype)
  return 2.0 * n ** 3 / time_fn(jax.jit(jnp.matmul), a, b, repeats=10, warmup=2)


def allocator_peak_mib() -> float | None:
  stats = jax.devices()[0].memory_stats()
  return stats["peak_bytes_in_use"] / _MIB if stats and "peak_bytes_in_use" in stats else None


def measure(name: str, dtype: str, height: int, width: int, batch_size: int, args, peak_rate: float) -> list:
  """Prints the figures of one config in one dtype; returns the loss of every step (warmup included)."""
  step = JaxStep(name, height, width, batch_size, overrides=(f"model.dtype={dtype!r}",))
  losses, times = [], []
  for i in range(args.warmup + args.steps):
    start = time.perf_counter()
    jax.block_until_ready(step())
    if i >= args.warmup:
      times.append(time.perf_counter() - start)
    losses.append(step.loss)
  seconds = statistics.median(times)
  memory, peak = step.memory, allocator_peak_mib()
  achieved = step.flops / seconds
  print(f"  {name:12s} {dtype:8s} compile {step.compile_seconds:6.1f} s | {batch_size / seconds:8.1f} images/s, "
        f"{1e3 * seconds:7.1f} ms/step (min {1e3 * min(times):.1f}) | XLA temp "
        f"{memory.temp_size_in_bytes / _MIB:.0f} MiB + arguments {memory.argument_size_in_bytes / _MIB:.0f} MiB"
        + (f", allocator peak so far {peak:.0f} MiB" if peak is not None else "")
        + f" | {step.flops / 1e9:.1f} GFLOP/step, {achieved / 1e12:.2f} TFLOP/s = {100 * achieved / peak_rate:.1f}% "
        f"of the {dtype} matmul rate | losses {losses[0]:.4f} -> {losses[-1]:.4f}")
  return losses


def main():
  parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
  parser.add_argument("--sizes", nargs="+", default=["256x320"], help="HxW, multiples of 32")
  parser.add_argument("--batch", type=int, default=12)
  parser.add_argument("--steps", type=int, default=10, help="timed steps of each")
  parser.add_argument("--warmup", type=int, default=2)
  parser.add_argument("--dtypes", nargs="+", default=list(DTYPES), choices=list(DTYPES))
  parser.add_argument("--configs", nargs="+", default=list(CONFIGS), choices=list(CONFIGS))
  parser.add_argument("--tolerance", type=float, default=0.05, help="relative loss difference that passes")
  parser.add_argument("--matmul-size", type=int, default=0, help="0: 8192 on an accelerator, 1024 on CPU")
  args = parser.parse_args()
  if args.steps < 1 or args.warmup < 0 or args.batch < 1:
    raise ValueError(f"--steps >= 1, --warmup >= 0, --batch >= 1 expected, got {args.steps}, {args.warmup}, "
                     f"{args.batch}")
  device = jax.devices()[0]
  print(f"device step benchmark: jax {jax.__version__} on {device.platform} {device.device_kind} "
        f"({jax.device_count()} device(s); the first is used)")
  n = args.matmul_size or (1024 if device.platform == "cpu" else 8192)
  rates = {dtype: matmul_rate(dtype, n) for dtype in args.dtypes}
  print("  matmul " + ", ".join(f"{dtype} {rate / 1e12:.2f} TFLOP/s" for dtype, rate in rates.items())
        + f" ({n}^3, median of 10)")
  failed = []
  for height, width in (parse_size(s) for s in args.sizes):
    print(f"\n== {height}x{width}, batch {args.batch}, {args.steps} timed steps after {args.warmup} warmup")
    for name in args.configs:
      losses = {dtype: measure(name, dtype, height, width, args.batch, args, rates[dtype]) for dtype in args.dtypes}
      if set(DTYPES) <= set(losses):
        worst = max(abs(b - f) / abs(f) for f, b in zip(losses["float32"], losses["bfloat16"]))
        verdict = "within" if worst <= args.tolerance else "OUTSIDE"
        print(f"  bfloat16 vs float32, {name}: largest relative loss difference over {len(losses['float32'])} steps "
              f"{worst:.4f}, {verdict} the tolerance {args.tolerance}")
        if worst > args.tolerance:
          failed.append(f"{name} at {height}x{width}")
  if failed:
    raise SystemExit(f"bfloat16 losses outside the tolerance: {', '.join(failed)}")


if __name__ == "__main__":
  main()
