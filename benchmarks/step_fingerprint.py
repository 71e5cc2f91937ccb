"""What a refactor of the train step must leave unchanged: per config, XLA's FLOPs and temp bytes of the compiled
step and every metric of one step from the same weights and batch (bitwise). Run it on two checkouts and compare
the JSONs: equal FLOPs, memory and metrics mean the same computation, so the same speed.

  python -m benchmarks.step_fingerprint [--size 64x96] [--batch 2] [--out FILE.json]
"""
import argparse
import json

from benchmarks.train_step import CONFIGS, JaxStep, parse_size  # first: XLA flags
import jax


def fingerprint(height: int, width: int, batch: int) -> dict:
  result = {}
  for name in CONFIGS:
    step = JaxStep(name, height, width, batch)
    step()
    result[name] = {"flops": step.flops, "temp_bytes": int(step.memory.temp_size_in_bytes),
                    "metrics": {k: float(v) for k, v in sorted(jax.device_get(step.metrics).items())}}
  return result


def main():
  parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  parser.add_argument("--size", default="64x96")
  parser.add_argument("--batch", type=int, default=2)
  parser.add_argument("--out")
  args = parser.parse_args()
  result = fingerprint(*parse_size(args.size), args.batch)
  for name, entry in result.items():
    print(f"{name}: {entry['flops'] / 1e9:.3f} GFLOP, XLA temp {entry['temp_bytes']} B, loss "
          f"{entry['metrics']['loss']!r}, {len(entry['metrics'])} metrics")
  if args.out:
    with open(args.out, "w") as f:
      json.dump(result, f, indent=1)


if __name__ == "__main__":
  main()
