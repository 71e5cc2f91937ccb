"""The ViT-B configs' train step next to the ResNet-18 ones (issue 14): parameters per group (all, and those the
config trains), compile time, XLA memory, FLOPs and step time, in float32 and bfloat16, side by side in one run.

Every step is built as the trainer builds it (``benchmarks.train_step.JaxStep``), from random weights (the cost does
not depend on them); the timed steps alternate between all of them, one step of each per round.

  python -m benchmarks.vit_step [--size 256x320] [--batch 4] [--steps 2] [--warmup 1]
                                [--configs monodepth2_r18 delightmono_r18 monodepth2_vitb delightmono_vitb]
                                [--dtypes float32 bfloat16]
"""
import argparse
import statistics

from benchmarks.common import alternating_times, peak_rss_mib, step_time_text  # first: XLA flags
import jax
import numpy as np

from benchmarks.train_step import JaxStep, load, parse_size
from delightmono_jax.models.layers import DTYPES
from delightmono_jax.train.optimizer import fixed_leaves

CONFIGS = ("monodepth2_r18", "delightmono_r18", "monodepth2_vitb", "delightmono_vitb")
_MIB = 2 ** 20
# XLA:CPU compiles the real networks' initialisers in a minute with rbg and in about three with threefry
# (benchmarks/init_compile.py); a benchmark needs random weights, not threefry's.
jax.config.update("jax_default_prng_impl", "rbg")


def parameter_counts(step: JaxStep) -> dict[str, tuple[int, int]]:
  """-> ``{group: (parameters, trained parameters)}``; a group no enabled term trains counts as untrained."""
  fixed = fixed_leaves(step.cfg.model)
  frozen = set(step.frozen_groups)
  counts = {}
  for group, tree in step.state.params.items():
    total = trained = 0
    for path, leaf in jax.tree_util.tree_leaves_with_path(tree):
      size = int(np.prod(leaf.shape))
      total += size
      if group not in frozen and not (fixed and fixed(group, tuple(getattr(k, "key", k) for k in path))):
        trained += size
    counts[group] = (total, trained)
  return counts


def main():
  parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
  parser.add_argument("--size", default="256x320", help="HxW, multiples of 32")
  parser.add_argument("--batch", type=int, default=4)
  parser.add_argument("--steps", type=int, default=2, help="timed rounds (one step of each)")
  parser.add_argument("--warmup", type=int, default=1)
  parser.add_argument("--configs", nargs="+", default=list(CONFIGS))
  parser.add_argument("--dtypes", nargs="+", default=list(DTYPES), choices=list(DTYPES))
  args = parser.parse_args()
  height, width = parse_size(args.size)
  print(f"== {height}x{width}, batch {args.batch}, jax {jax.__version__} on {jax.devices()[0].device_kind} "
        f"({load()})")
  steps = {}
  for name in args.configs:
    for dtype in args.dtypes:
      step = JaxStep(name, height, width, args.batch, overrides=(f"model.dtype={dtype!r}",))
      steps[f"{name} {dtype}"] = step
      memory = step.memory
      print(f"  {name:16s} {dtype:8s} compile {step.compile_seconds:6.1f} s | XLA temp "
            f"{memory.temp_size_in_bytes / _MIB:6.0f} MiB + arguments {memory.argument_size_in_bytes / _MIB:5.0f} MiB "
            f"| {step.flops / 1e9:7.1f} GFLOP/step", flush=True)
    counts = parameter_counts(steps[f"{name} {args.dtypes[0]}"])
    print(f"  {name:16s} parameters (trained / all), by group: " + ", ".join(
        f"{group} {trained / 1e6:.2f}M / {total / 1e6:.2f}M" for group, (total, trained) in counts.items()),
        flush=True)
  for step in steps.values():
    for _ in range(args.warmup):
      jax.block_until_ready(step())
  times, cpu_times = alternating_times(steps, args.steps)
  print(f"  {args.steps} timed rounds after {args.warmup} warmup ({load()}):")
  medians = {label: statistics.median(t) for label, t in times.items()}
  for label, seconds in medians.items():
    print(f"  {label:25s} {args.batch / seconds:6.2f} images/s, {step_time_text(times[label])}, CPU "
          f"{statistics.median(cpu_times[label]):.1f} s/step, last loss {steps[label].loss:.4f}")
  for dtype in args.dtypes:
    for vit, resnet in (("monodepth2_vitb", "monodepth2_r18"), ("delightmono_vitb", "delightmono_r18")):
      if f"{vit} {dtype}" in medians and f"{resnet} {dtype}" in medians:
        print(f"  {vit} / {resnet} step time, {dtype}: "
              f"{medians[f'{vit} {dtype}'] / medians[f'{resnet} {dtype}']:.2f}")
  print(f"  process peak RSS {peak_rss_mib():.0f} MiB")


if __name__ == "__main__":
  main()
