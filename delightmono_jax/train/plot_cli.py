"""`delightmono plot WORKDIR`: PNGs of a run's ``metrics.jsonl`` over steps, without TensorBoard.

Writes ``WORKDIR/plots/`` (or ``--out``): ``losses.png`` (the total loss and each term, the logged window means,
log scale), ``gradients.png`` (each parameter group's gradient norm, where logged), ``validation.png`` (every
``val/*`` value) and ``learning_rate.png``. Needs matplotlib (``pip install -e ".[plot]"``).
"""
import argparse
import json
import math
import pathlib

PANELS = (   # file, title, which keys, log scale
    ("losses.png", "training loss terms (window means)", lambda k: k == "loss" or k.startswith("loss/"), True),
    ("gradients.png", "gradient norm per parameter group", lambda k: k.startswith("grad_norm/"), True),
    ("validation.png", "validation", lambda k: k.startswith("val/"), False),
    ("learning_rate.png", "learning rate", lambda k: k == "learning_rate", True),
)


def add_arguments(parser: argparse.ArgumentParser) -> None:
  parser.add_argument("workdir", help="a training workdir (with metrics.jsonl)")
  parser.add_argument("--out", help="folder for the PNGs (default: WORKDIR/plots)")


def read_series(path: pathlib.Path) -> dict[str, tuple[list, list]]:
  """metrics.jsonl -> {key: (steps, values)}, the last row of a step winning, rows cut by a crash skipped."""
  if not path.is_file():
    raise FileNotFoundError(f"{str(path)!r} does not exist: not a training workdir, or no step was logged yet")
  by_step: dict[int, dict] = {}
  for line in path.read_text(encoding="utf-8").splitlines():
    try:
      row = json.loads(line)
      by_step.setdefault(int(row["step"]), {}).update(row)
    except (ValueError, KeyError, TypeError):
      continue
  series: dict[str, tuple[list, list]] = {}
  for step in sorted(by_step):
    for key, value in by_step[step].items():
      if key != "step" and isinstance(value, (int, float)) and math.isfinite(value):
        series.setdefault(key, ([], []))
        series[key][0].append(step)
        series[key][1].append(float(value))
  return series


def plot(workdir, out=None) -> list[pathlib.Path]:
  """-> the PNGs written (a panel without any logged key is left out)."""
  try:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
  except ImportError:
    raise ValueError('delightmono plot needs matplotlib, which is not installed: pip install -e ".[plot]" (or '
                     "pip install matplotlib)") from None
  workdir = pathlib.Path(workdir)
  series = read_series(workdir / "metrics.jsonl")
  folder = pathlib.Path(out) if out else workdir / "plots"
  folder.mkdir(parents=True, exist_ok=True)
  written = []
  for name, title, wanted, log_scale in PANELS:
    keys = sorted(k for k in series if wanted(k))
    if not keys:
      continue
    fig, ax = plt.subplots(figsize=(8, 4.5))
    for key in keys:
      steps, values = series[key]
      ax.plot(steps, values, marker="o" if len(steps) < 20 else None, label=key)
    if log_scale and all(v > 0 for k in keys for v in series[k][1]):
      ax.set_yscale("log")
    ax.set_xlabel("step")
    ax.set_title(f"{workdir.name}: {title}")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    written.append(folder / name)
    fig.savefig(written[-1], dpi=100)
    plt.close(fig)
  if not written:
    raise ValueError(f"{workdir / 'metrics.jsonl'} holds no finite values to plot")
  return written


def run(args) -> int:
  for path in plot(args.workdir, args.out):
    print(f"wrote {path}")
  return 0
