"""A change to the train step, timed before and after in one process, one step of each per round in alternation so
that the machine's load moves both alike. The change is either to one module (``--rev``: the step compiled with the
module as it is at that git revision, against the working tree's) or to the config (``--overrides``: the config as
it is, against it with the overrides, such as ``loss.degradation_statistics=joint``).

The old version's source runs in a module of its own, whose functions stand in for the installed module's while the
old step is traced and compiled. Only what the package reaches through the module's attributes is swapped
(``loss_terms.compute_terms``); a name that another module imported with ``from ... import name`` keeps the working
tree's version. ``benchmarks/step_fingerprint.py`` tells whether the two are the same computation; this, how long
each takes.

  python -m benchmarks.step_ab (--rev REV [--module delightmono_jax/train/loss_terms.py] | --overrides KEY=VALUE ...)
                               [--config delightmono] [--size 128x160] [--batch 4] [--rounds 10]
"""
import argparse
import contextlib
import importlib
import pathlib
import statistics
import subprocess
import types

from benchmarks.common import alternating_times, step_time_text  # first: XLA flags
from benchmarks.train_step import CONFIGS, JaxStep, parse_size

REPO = pathlib.Path(__file__).resolve().parents[1]
DEFAULT_MODULE = "delightmono_jax/train/loss_terms.py"


def module_at(path: str, rev: str) -> types.ModuleType:
  """The module at ``path`` (relative to the repository) as it is at git revision ``rev``, executed afresh."""
  shown = subprocess.run(["git", "show", f"{rev}:{path}"], cwd=REPO, capture_output=True, text=True)
  if shown.returncode != 0:
    raise ValueError(f"--rev {rev!r} --module {path!r}: git show failed: {shown.stderr.strip()}")
  module = types.ModuleType(f"{path}@{rev}")
  exec(compile(shown.stdout, f"{rev}:{path}", "exec"), module.__dict__)
  return module


@contextlib.contextmanager
def swapped(target: types.ModuleType, replacement: types.ModuleType):
  """Within the block, each function that ``replacement`` defines itself (not one it imported) and ``target`` also
  has is ``replacement``'s on ``target``; the originals come back on exit."""
  names = [name for name, value in vars(replacement).items()
           if isinstance(value, types.FunctionType) and value.__module__ == replacement.__name__
           and hasattr(target, name)]
  originals = {name: getattr(target, name) for name in names}
  try:
    for name in names:
      setattr(target, name, getattr(replacement, name))
    yield names
  finally:
    for name, value in originals.items():
      setattr(target, name, value)


def build_pair(args, height: int, width: int) -> tuple[str, JaxStep, JaxStep]:
  """(what is compared, the step before the change, the step after it)."""
  if args.overrides:
    before = JaxStep(args.config, height, width, args.batch)
    after = JaxStep(args.config, height, width, args.batch, overrides=args.overrides)
    return f"{args.config} against {args.config} with {' '.join(args.overrides)}", before, after
  installed = importlib.import_module(args.module.removesuffix(".py").replace("/", "."))
  with swapped(installed, module_at(args.module, args.rev)) as names:
    before = JaxStep(args.config, height, width, args.batch)
  after = JaxStep(args.config, height, width, args.batch)
  compared = f"{args.module} at {args.rev} ({len(names)} functions swapped) against the working tree; {args.config}"
  return compared, before, after


def parse_args(argv=None) -> argparse.Namespace:
  parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  change = parser.add_mutually_exclusive_group(required=True)
  change.add_argument("--rev", help="the git revision of the 'before' version of --module")
  change.add_argument("--overrides", nargs="+", help="config overrides (key=value) of the 'after' step")
  parser.add_argument("--module", help="with --rev: the module to compare (default: " + DEFAULT_MODULE + ")")
  parser.add_argument("--config", default="delightmono", help=f"one of {sorted(CONFIGS)} or a config name")
  parser.add_argument("--size", default="128x160")
  parser.add_argument("--batch", type=int, default=4)
  parser.add_argument("--rounds", type=int, default=10)
  args = parser.parse_args(argv)
  if args.overrides and args.module:
    parser.error("--module goes with --rev; --overrides changes the config, not a module")
  args.module = args.module or DEFAULT_MODULE
  return args


def main():
  args = parse_args()
  height, width = parse_size(args.size)
  compared, before, after = build_pair(args, height, width)
  print(f"{compared}, {args.size}, batch {args.batch}; XLA: {before.flops / 1e9:.3f} -> {after.flops / 1e9:.3f} "
        f"GFLOP/step, temp {before.memory.temp_size_in_bytes} -> {after.memory.temp_size_in_bytes} B")
  for step in (before, after):   # the first call of a compiled step faults its buffers in: untimed
    step()
  times, _ = alternating_times({"before": before, "after": after}, args.rounds)
  for name, values in times.items():
    print(f"  {name:6s} {step_time_text(values)} over {len(values)} rounds")
  print(f"  before / after: {statistics.median(times['before']) / statistics.median(times['after']):.3f}")


if __name__ == "__main__":
  main()
