"""What is live at the train step's memory peak: XLA's own breakdown, grouped by network.

Compiles the trainer's step (``train_step.JaxStep``) with XLA's dump switched on, reads the "Stack trace breakdown
for peak usage" of the compiled module's live-range file (every buffer live at the peak, by the JAX operation that
made it) and prints the bytes of each group: the four networks (forward activations and their gradients), the
warps' bilinear gathers, XLA's layout copies, the step's other operations (losses, light field, Adam) and its
arguments (state, batch); "other" holds the buffers XLA names after no JAX operation. ``--tree N`` also prints
the breakdown itself down to depth N.

  python -m benchmarks.peak_memory [--config delightmono] [--size 256x320] [--batch 12] [--remat none] [--tree 1]
"""
import argparse
import collections
import glob
import os
import re
import sys
import tempfile

_MIB = 2 ** 20
ARGUMENTS = "arguments (state, batch)"   # the nodes named after the step's arguments, "state" and "batch"
# (group, substring of the operation's name), first match wins.
GROUPS = (("ReflectanceNet", "ReflectanceNet"), ("ViTDepthNet", "ViTDepthNet"), ("DepthNet", "DepthNet"),
          ("PoseNet", "PoseNet"), ("IlluminationNet", "IlluminationNet"),
          ("warps' bilinear gathers", "take_along_axis"), ("XLA layout copies", "transpose_copy"),
          ("other operations (losses, light field, Adam)", "jit(train_step)"))
_NODE = re.compile(r"^(?P<indent>.*?)(?:├── |└── )?(?P<name>[^\s│├└].*?) \((?P<percent>\d+\.\d)%, total: "
                   r"(?P<bytes>[\d ]+) bytes")


def peak_breakdown(text: str) -> list[tuple[int, str, int]]:
  """(depth, name, bytes) of every node of the live-range file's peak breakdown, depth 0 being the whole module."""
  lines = text.split("\n")
  starts = [i for i, line in enumerate(lines) if "Stack trace breakdown for peak usage" in line]
  if not starts:
    raise ValueError("no 'Stack trace breakdown for peak usage' in the live-range file: this XLA does not write it")
  nodes, root_indent = [], None
  for line in lines[starts[0] + 1:]:
    match = _NODE.match(line)
    if match is None:
      break
    indent = len(match["indent"])   # the root's, then 2 more for its children and 4 more per level below
    if nodes and indent <= root_indent:
      break
    root_indent = indent if root_indent is None else root_indent
    depth = 0 if not nodes else (indent - root_indent - 2) // 4 + 1
    nodes.append((depth, match["name"], int(match["bytes"].replace(" ", ""))))
  return nodes


def grouped(nodes) -> dict[str, int]:
  """Bytes per group (``ARGUMENTS``, ``GROUPS``, "other") of the module's direct children (depth 1), largest
  first."""
  totals = collections.Counter()
  for depth, name, size in nodes:
    if depth == 1:
      if name.split(".")[0] in ("state", "batch"):
        group = ARGUMENTS
      else:
        group = next((group for group, key in GROUPS if key in name), "other")
      totals[group] += size
  return dict(totals.most_common())


def main():
  parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
  parser.add_argument("--config", default="delightmono", help="a label of train_step.CONFIGS, or a config name")
  parser.add_argument("--size", default="256x320", help="HxW, multiples of 32")
  parser.add_argument("--batch", type=int, default=12)
  parser.add_argument("--remat", default="none", help="train.remat policy")
  parser.add_argument("--tree", type=int, default=0, help="also print the breakdown down to this depth")
  parser.add_argument("--min-percent", type=float, default=1.0, help="tree nodes below this share are left out")
  args = parser.parse_args()
  with tempfile.TemporaryDirectory(prefix="peak_memory-") as dump:   # XLA writes thousands of files there
    # XLA reads its flags once, when the backend starts: set before jax is imported (delightmono_jax adds its own).
    os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") + f" --xla_dump_to={dump} "
                               "--xla_dump_hlo_module_re=jit_train_step").strip()
    from benchmarks.train_step import JaxStep, parse_size
    import jax
    jax.config.update("jax_default_prng_impl", "rbg")   # as benchmarks/remat.py: random weights compile faster
    height, width = parse_size(args.size)
    step = JaxStep(args.config, height, width, args.batch, overrides=(f"train.remat={args.remat!r}",))
    files = glob.glob(os.path.join(dump, "*jit_train_step*after_optimizations-live-range.txt"))
    if len(files) != 1:
      sys.exit(f"expected one live-range file of the train step in {dump}, found {files}")
    with open(files[0]) as f:
      nodes = peak_breakdown(f.read())
  temp = step.memory.temp_size_in_bytes
  print(f"{args.config}, {height}x{width}, batch {args.batch}, train.remat={args.remat}: XLA temp {temp / _MIB:.0f} "
        f"MiB, arguments {step.memory.argument_size_in_bytes / _MIB:.0f} MiB; live at the peak "
        f"{nodes[0][2] / _MIB:.0f} MiB:")
  for group, size in grouped(nodes).items():
    print(f"  {group:44s} {size / _MIB:8.0f} MiB {100 * size / nodes[0][2]:5.1f}%")
  if args.tree:
    print("breakdown:")
    for depth, name, size in nodes:
      if depth <= args.tree and size >= args.min_percent / 100 * nodes[0][2]:
        print(f"  {'  ' * depth}{name[:110]}  {size / _MIB:.1f} MiB")


if __name__ == "__main__":
  main()
