"""Rematerialisation (``train.remat``): the train step's XLA memory and step time under each policy, side by side.

Per size and policy: XLA's memory analysis of the trainer's compiled step (temp: the buffers live during the
step; arguments: state and batch), compile time, and the median step time of alternating timed rounds (one step of
each policy per round, the order rotated every round); then each policy's temp bytes and step time as ratios of
those without rematerialisation (the targets: temp <= 0.60, time <= 1.3).

  python -m benchmarks.remat [--config delightmono] [--sizes 256x320 128x160] [--batch 12 4] [--steps 3]
"""
import argparse
import statistics

from benchmarks.common import alternating_times, release_free_heap, step_time_text, time_fn  # first: XLA flags
import jax
from benchmarks.train_step import CONFIGS, JaxStep, load, parse_size
from delightmono_jax.models.layers import REMAT_POLICIES

_MIB = 2 ** 20
# XLA:CPU compiles the real networks' initialisers in a minute with rbg and in about three with JAX's default
# threefry (benchmarks/init_compile.py); a benchmark needs random weights, not threefry's.
jax.config.update("jax_default_prng_impl", "rbg")


def measure_size(name: str, height: int, width: int, batch_size: int, steps: int) -> None:
  print(f"\n== {name}, {height}x{width}, batch {batch_size} ({load()})")
  runs = {}
  for policy in REMAT_POLICIES:
    runs[policy] = JaxStep(name, height, width, batch_size, overrides=(f"train.remat={policy!r}",))
    memory = runs[policy].memory
    print(f"  {policy:16s} compile {runs[policy].compile_seconds:6.1f} s, XLA memory: temp "
          f"{memory.temp_size_in_bytes / _MIB:7.0f} MiB + arguments {memory.argument_size_in_bytes / _MIB:.0f} MiB")
  first_losses = {}
  for policy, run in runs.items():
    time_fn(run, repeats=1, warmup=0)   # the first call of a compiled step allocates
    first_losses[policy] = run.loss
    release_free_heap()
  times, _ = alternating_times(runs, steps)
  base_temp = runs["none"].memory.temp_size_in_bytes
  base_time = statistics.median(times["none"])
  print(f"  {steps} timed rounds after 1 warmup ({load()}):")
  for policy, run in runs.items():
    seconds = statistics.median(times[policy])
    temp_ratio = run.memory.temp_size_in_bytes / base_temp
    print(f"  {policy:16s} {step_time_text(times[policy])} | temp x{temp_ratio:.2f}, time "
          f"x{seconds / base_time:.2f} of no remat | loss of step 1 {first_losses[policy]:.6f}, of the last "
          f"{run.loss:.6f}")


def main():
  parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
  parser.add_argument("--config", default="delightmono", choices=list(CONFIGS))
  parser.add_argument("--sizes", nargs="+", default=["256x320", "128x160"], help="HxW, multiples of 32")
  parser.add_argument("--batch", nargs="+", type=int, default=[12, 4], help="one per size, or one for all")
  parser.add_argument("--steps", type=int, default=3, help="timed rounds (one step of each policy)")
  args = parser.parse_args()
  sizes = [parse_size(s) for s in args.sizes]
  if len(args.batch) not in (1, len(sizes)):
    raise ValueError(f"--batch: expected 1 or {len(sizes)} values (one per size), got {args.batch}")
  if args.steps < 1:
    raise ValueError(f"--steps: expected >= 1, got {args.steps}")
  batches = args.batch * len(sizes) if len(args.batch) == 1 else args.batch
  for (height, width), batch_size in zip(sizes, batches):
    measure_size(args.config, height, width, batch_size, args.steps)


if __name__ == "__main__":
  main()
