"""Tables and figures of the accuracy studies, from the JSONs ``benchmarks/accuracy.py`` wrote.

Per study folder: ``tables.md`` (the paper's 7 columns, mean and sample standard deviation over seeds, overall and in
the darkest quarter of ground-truth illumination; each row paired with the baseline run of the same seed, with the
Student-t interval of the mean change, the sign test's p and the pairs' correlation; the ablation table in the layout
of the paper's Table 3),
``quartiles.png`` (abs_rel per illumination quartile for each row, bars at the seeds' mean, whiskers at their min and
max), ``curves.png`` (validation abs_rel against steps) and, where the runs' checkpoints are still on disk,
``qualitative.png`` (test frames: input | ground-truth depth | baseline | DeLightMono | R | L).
"""
import dataclasses
import json
import math
import pathlib

import numpy as np

from delightmono_jax.eval.depth_eval import t_interval_half_width

COLUMNS = (("abs_rel", "Abs Rel"), ("sq_rel", "Sq Rel"), ("rmse", "RMSE"), ("rmse_log", "RMSE log"),
           ("a1", "δ<1.25"), ("a2", "δ<1.25²"), ("a3", "δ<1.25³"))
TERMS = (("pe_image", "L_pe^I"), ("pe_reflectance", "L_pe^R"), ("degradation", "L_dg"),
         ("reconstruction", "L_rec"), ("ratio", "L_ratio"))
BASELINE, FULL = "monodepth2_r18", "delightmono_r18"


def load_runs(folder: pathlib.Path) -> dict:
  """row name -> list of run records (one per seed, in seed order)."""
  rows = {}
  for file in sorted(folder.glob("*-seed*.json")):
    record = json.loads(file.read_text())
    rows.setdefault(record["row"], []).append(record)
  return {row: sorted(runs, key=lambda r: r["seed"]) for row, runs in rows.items()}


def overall(record: dict) -> dict:
  return record["test"]["depth"]["metrics"]


def darkest(record: dict) -> dict:
  """The metrics of the darkest quarter (NaN where no pixel fell into it)."""
  return record["test"]["illumination_strata"]["bins"][0].get("metrics", dict.fromkeys(dict(COLUMNS), np.nan))


def _cell(values) -> str:
  values = np.asarray(values, np.float64)
  if len(values) == 1:
    return f"{values[0]:.4f}"
  return f"{values.mean():.4f} ± {values.std(ddof=1):.4f}"


def metrics_table(rows: dict, reference: dict, pick) -> str:
  head = "| row | seeds | " + " | ".join(title for _, title in COLUMNS) + " |"
  lines = [head, "|" + " --- |" * (len(COLUMNS) + 2)]
  lines.append("| flat wall (median gt depth) | - | " + " | ".join(f"{pick(reference)[k]:.4f}" for k, _ in COLUMNS)
               + " |")
  for name, runs in rows.items():
    lines.append(f"| {name} | {len(runs)} | " + " | ".join(_cell([pick(r)[k] for r in runs]) for k, _ in COLUMNS)
                 + " |")
  return "\n".join(lines)


def ablation_table(rows: dict) -> str:
  """The paper's Table 3: which terms are on, then Abs Rel, Sq Rel, RMSE."""
  lines = ["| " + " | ".join(title for _, title in TERMS) + " | seeds | Abs Rel | Sq Rel | RMSE |",
           "|" + " :-: |" * len(TERMS) + " --- | --- | --- | --- |"]
  for name, runs in rows.items():
    loss = runs[0]["config"]["loss"]
    marks = " | ".join("✓" if loss[f"use_{term}"] else "" for term, _ in TERMS)
    cells = " | ".join(_cell([overall(r)[k] for r in runs]) for k in ("abs_rel", "sq_rel", "rmse"))
    lines.append(f"| {marks} | {len(runs)} | {cells} | <!-- {name} -->")
  return "\n".join(lines)


def _mean_change(change: list) -> str:
  """The mean change, ± the changes' standard deviation and the Student-t 95 % interval of the mean (2+ pairs)."""
  if len(change) < 2:
    return f"{np.mean(change):+.1f} %"
  mean, half = np.mean(change), t_interval_half_width(change)
  return f"{mean:+.1f} ± {np.std(change, ddof=1):.1f} %, CI {mean - half:+.1f} to {mean + half:+.1f}"


def sign_test_p(change: list) -> float:
  """Two-sided exact sign test: the chance, if a row made no difference (each pair equally likely to fall either
  way), of pairs at least as one-sided as these; ties are left out."""
  signs = [c < 0 for c in change if c != 0]
  n, lower = len(signs), sum(signs)
  tail = sum(math.comb(n, k) for k in range(min(lower, n - lower) + 1)) / 2 ** n
  return min(1.0, 2 * tail)


def pairs_correlation(values: list, baseline_values: list) -> str:
  """Pearson's r between a row's and the baseline's abs_rel over the seeds they share ("-" below 3 pairs, where r is
  +-1 whatever the data): how much pairing by seed takes out of the comparison's noise."""
  if len(values) < 3:
    return "-"
  return f"{np.corrcoef(values, baseline_values)[0, 1]:+.2f}"


def paired_table(rows: dict) -> str:
  """Each row against the baseline run of the same seed (one ``train.seed`` gives every row the same depth-net init
  and batch order): abs_rel's relative change per seed, overall and in the darkest quarter; its mean (± the changes'
  standard deviation and the Student-t 95 % interval of the mean over two or more pairs); in how many pairs the row
  is lower, with the sign test's p; the pairs' correlation. "" when no row has a seed the baseline also ran."""
  baseline = {run["seed"]: run for run in rows.get(BASELINE, [])}
  lines = []
  for name, runs in rows.items():
    pairs = [(run, baseline[run["seed"]]) for run in runs if name != BASELINE and run["seed"] in baseline]
    if not pairs:
      continue
    cells = []
    for pick in (overall, darkest):
      values, baseline_values = ([pick(r)["abs_rel"] for r in side] for side in zip(*pairs))
      change = [100 * (v / b - 1) for v, b in zip(values, baseline_values)]
      cells += [", ".join(f"seed {run['seed']}: {c:+.1f} %" for (run, _), c in zip(pairs, change)),
                _mean_change(change), f"{sum(c < 0 for c in change)} of {len(change)}, p {sign_test_p(change):.3g}",
                pairs_correlation(values, baseline_values)]
    lines.append(f"| {name} | " + " | ".join(cells) + " |")
  if not lines:
    return ""
  head = ("| row | abs_rel against the baseline, per seed | mean | lower | r | darkest quarter, per seed | mean "
          "| lower | r |\n" + "|" + " --- |" * 9)
  return head + "\n" + "\n".join(lines)


def _pyplot():
  import matplotlib
  matplotlib.use("Agg")
  import matplotlib.pyplot as plt
  return plt


def _save(plt, fig, ax, path, xlabel: str, ylabel: str) -> None:
  ax.set_xlabel(xlabel)
  ax.set_ylabel(ylabel)
  ax.legend(fontsize=7)
  fig.tight_layout()
  fig.savefig(path, dpi=120)
  plt.close(fig)


def quartile_figure(rows: dict, reference: dict, path: pathlib.Path) -> None:
  plt = _pyplot()
  names = ["flat wall", *rows]
  def by_quartile(record):
    return [b.get("metrics", {}).get("abs_rel", np.nan) for b in record["test"]["illumination_strata"]["bins"]]

  per_row = [[by_quartile(reference)]] + [[by_quartile(r) for r in runs] for runs in rows.values()]
  fig, ax = plt.subplots(figsize=(8, 4))
  width = 0.8 / len(names)
  for i, (name, values) in enumerate(zip(names, per_row)):
    values = np.asarray(values)
    mean = values.mean(0)
    err = np.stack([mean - values.min(0), values.max(0) - mean])
    ax.bar(np.arange(4) + (i - (len(names) - 1) / 2) * width, mean, width, yerr=err, capsize=2,
           label=f"{name} ({len(values)} seed{'s' * (len(values) > 1)})" if name != "flat wall" else name)
  ax.set_xticks(range(4), ["q1 (darkest)", "q2", "q3", "q4 (brightest)"])
  _save(plt, fig, ax, path, "quartile of ground-truth illumination", "abs_rel (test split)")


def curve_figure(rows: dict, reference: dict, path: pathlib.Path) -> None:
  plt = _pyplot()
  fig, ax = plt.subplots(figsize=(7, 4))
  for i, (name, runs) in enumerate(rows.items()):
    for j, run in enumerate(runs):
      curve = [(c["step"], c["val/abs_rel"]) for c in run["learning_curve"] if "val/abs_rel" in c]
      if curve:
        steps, values = zip(*curve)
        ax.plot(steps, values, color=f"C{i}", alpha=0.9 if j == 0 else 0.5, marker=".",
                label=name if j == 0 else None)
  ax.axhline(overall(reference)["abs_rel"], color="k", linestyle="--", label="flat wall (test)")
  _save(plt, fig, ax, path, "training step", "val abs_rel")


def qualitative_figure(runs_dir: pathlib.Path, data: str, path: pathlib.Path, frames=(0, 90, 180, 270)) -> bool:
  """input | gt depth | baseline depth | DeLightMono depth | R | L for a few test frames (seed 0's checkpoints);
  False when a checkpoint is missing."""
  import cv2
  from delightmono_jax.data import build_dataset
  from delightmono_jax.eval import export
  from delightmono_jax.eval.inference import load_predictor
  workdirs = [runs_dir / f"{BASELINE}-seed0", runs_dir / f"{FULL}-seed0"]
  if not all((w / "checkpoints").is_dir() for w in workdirs):
    return False
  (_, base), (cfg_f, full) = load_predictor(str(workdirs[0])), load_predictor(str(workdirs[1]))
  dataset = build_dataset("synthetic", data, "test", cfg_f.data.height, cfg_f.data.width, frame_offsets=(0,),
                          augment=False, ground_truth=True)
  rows = []
  for index in frames:
    sample = dataset[index % len(dataset)]
    image = np.asarray(sample["images"][0])[None]
    gt = np.asarray(sample["depth_gt"])
    out_b, out_f = base(image), full(image)
    valid = gt > 0
    scale = lambda depth: depth[0, ..., 0] * np.median(gt[valid]) / np.median(depth[0, ..., 0][valid])  # noqa: E731
    depths = [np.where(valid, gt, 0), scale(out_b["depth"]), scale(out_f["depth"])]
    lo, hi = np.percentile(gt[valid], [2, 98])
    coloured = [cv2.applyColorMap(np.round(255 * np.clip((1 / np.maximum(d, 1e-6) - 1 / hi) / (1 / lo - 1 / hi), 0, 1))
                                  .astype(np.uint8), export.COLORMAP) for d in depths]  # one scale for all three
    tiles = [export.to_bgr8(image[0] / 255.0 if image.dtype == np.uint8 else image[0]), *coloured,
             export.to_bgr8(out_f["reflectance"][0]), export.to_bgr8(np.repeat(out_f["light"][0], 3, -1))]
    rows.append(np.concatenate([cv2.resize(t, (cfg_f.data.width, cfg_f.data.height)) for t in tiles], axis=1))
  cv2.imwrite(str(path), np.concatenate(rows, axis=0))
  return True


def _error_tile(depth, gt) -> np.ndarray:
  """abs_rel per pixel after the protocol's median scaling, 0 (black) to 0.5 (white), BGR uint8 at the model's
  resolution (``depth``'s; the ground truth resized to it, nearest)."""
  import cv2
  gt = cv2.resize(gt, depth.shape[::-1], interpolation=cv2.INTER_NEAREST)
  valid = gt > 0
  depth = depth * np.median(gt[valid]) / np.median(depth[valid])
  error = np.where(valid, np.abs(depth - gt) / np.maximum(gt, 1e-6), 0.0)
  return np.repeat(np.round(255 * np.clip(error / 0.5, 0, 1)).astype(np.uint8)[..., None], 3, -1)


def enhancement_figure(runs_dir: pathlib.Path, data: str, path: pathlib.Path, finished: set[str]) -> bool:
  """The darkest test frame (lowest mean ground-truth illumination) as each row's depth net sees it (raw, CLAHE,
  LIME, SCI), and below it that row's seed-0 abs_rel map (black 0, white 0.5; grey where its checkpoint is not on
  disk or its seed-0 run is not among the ``finished`` rows, so a run in progress is never drawn); False when no
  map is."""
  import cv2
  from delightmono_jax import config as config_lib
  from delightmono_jax.data import build_dataset, enhance
  from delightmono_jax.eval.export import to_bgr8
  from delightmono_jax.eval.inference import load_predictor
  workdirs = {"none": runs_dir / "main" / f"{BASELINE}-seed0",
              **{m: runs_dir / "enhancement" / f"enhance_{m}-seed0" for m in ("clahe", "lime", "sci")}}
  present = {m: w for m, w in workdirs.items()
             if (w / "checkpoints").is_dir() and w.name.removesuffix("-seed0") in finished}
  if not present:
    return False
  cfg, _ = load_predictor(str(next(iter(present.values()))), outputs=("depth",))
  height, width = cfg.data.height, cfg.data.width
  dataset = build_dataset("synthetic", data, "test", height, width, frame_offsets=(0,), ground_truth=True)
  darkest_index = min(range(len(dataset)), key=lambda i: float(np.mean(dataset[i]["illumination_gt"])))
  sample = dataset.sample(darkest_index, uint8=True)
  frame, gt = sample["images"][:1], np.asarray(sample["depth_gt"])
  sci_file = runs_dir / "enhancement" / "sci_enhancer.npz"
  top, bottom = [], []
  for method, workdir in workdirs.items():
    data_cfg = dataclasses.replace(config_lib.DataConfig(), enhance=method, sci_weights=str(sci_file))
    seen = (frame if method == "none" else enhance.from_config(data_cfg)(frame)
            if method != "sci" or sci_file.is_file() else None)
    top.append(np.full((height, width, 3), 128, np.uint8) if seen is None else to_bgr8(seen[0] / 255.0))
    if method in present:
      depth = load_predictor(str(workdir), outputs=("depth",))[1](frame)["depth"][0, ..., 0]
      bottom.append(_error_tile(depth, gt))
    else:
      bottom.append(np.full((height, width, 3), 128, np.uint8))
  cv2.imwrite(str(path), np.concatenate([np.concatenate(top, 1), np.concatenate(bottom, 1)], 0))
  return True


def enhancement_table(rows: dict) -> str:
  """The paper's Table 1: Abs Rel, Sq Rel, δ<1.25, δ<1.25² overall and in the darkest quarter, per method."""
  columns = (("abs_rel", "Abs Rel"), ("sq_rel", "Sq Rel"), ("a1", "δ<1.25"), ("a2", "δ<1.25²"))
  lines = ["| method | seeds | " + " | ".join(t for _, t in columns) + " | "
           + " | ".join(f"{t} (darkest)" for _, t in columns) + " |", "|" + " --- |" * (2 + 2 * len(columns))]
  named = {BASELINE: "Monodepth2", FULL: "DeLightMono"}   # the main study's JSONs predate data.enhance
  for name, runs in rows.items():
    method = named[name] if name in named else runs[0]["config"]["data"]["enhance"].upper()
    cells = [_cell([pick(r)[k] for r in runs]) for pick in (overall, darkest) for k, _ in columns]
    lines.append(f"| {method} | {len(runs)} | " + " | ".join(cells) + f" | <!-- {name} -->")
  return "\n".join(lines)


def write_study(folder: pathlib.Path, reference: dict, runs_dir: pathlib.Path | None = None) -> str:
  rows = load_runs(folder)
  if not rows:
    return ""
  if folder.name in ("ablations", "enhancement", "diagnosis"):  # the first and last rows are the main study's
    main = load_runs(folder.parent / "main")
    rows.update({name: main[name] for name in (BASELINE, FULL) if name in main})
  order = sorted(rows, key=lambda n: (n != BASELINE, n == FULL, n))
  rows = {name: rows[name] for name in order}
  text = [f"## {folder.name}", "", "Test split, overall:", "", metrics_table(rows, reference, overall), "",
          "Darkest quarter of ground-truth illumination:", "",
          metrics_table(rows, reference, lambda r: darkest(r)), ""]
  paired = paired_table(rows)
  if paired:
    text += ["Paired with the baseline run of the same seed (abs_rel's relative change; the mean ± the changes' "
             "standard deviation, and the Student-t 95 % interval of the mean; \"lower\": in how many pairs it is "
             "lower, and the two-sided sign test's p, the chance of pairs at least as one-sided if the row made no "
             "difference; each row is tested alone, with no correction for the many rows; r: the correlation of the "
             "row's and the baseline's abs_rel over the pairs, which pairing needs to be positive to help):", "",
             paired, ""]
  if folder.name == "ablations":
    text += ["Ablations (the paper's Table 3 layout):", "", ablation_table(rows), ""]
  if folder.name == "enhancement":
    text += ["Enhancement baselines (the paper's Table 1 layout):", "", enhancement_table(rows), ""]
    finished = {name for name, runs in rows.items() if any(r["seed"] == 0 for r in runs)}
    drawn = runs_dir is not None and enhancement_figure(runs_dir, reference["data"]["path"],
                                                        folder / "dark_frame.png", finished)
    if drawn or (folder / "dark_frame.png").is_file():   # kept, as the qualitative figure is, without checkpoints
      text += ["The darkest test frame as each row sees it (raw, CLAHE, LIME, SCI) and its abs_rel map "
               "(black 0, white 0.5):", "", "![the darkest test frame under each enhancement](dark_frame.png)", ""]
  quartile_figure(rows, reference, folder / "quartiles.png")
  curve_figure(rows, reference, folder / "curves.png")
  text += ["![abs_rel per illumination quartile](quartiles.png)", "", "![validation curves](curves.png)", ""]
  drawn = runs_dir is not None and qualitative_figure(runs_dir / folder.name, reference["data"]["path"],
                                                      folder / "qualitative.png")
  if drawn or (folder / "qualitative.png").is_file():   # one drawn when the seed-0 checkpoints were on disk is kept
    text += ["![test frames: input, gt depth, baseline, DeLightMono, R, L](qualitative.png)", ""]
  (folder / "tables.md").write_text("\n".join(text))
  return "\n".join(text)


def write_all(results: pathlib.Path, runs_dir: pathlib.Path | None = None) -> None:
  for folder in sorted(p for p in results.iterdir() if (p / "flat_wall.json").is_file()):
    text = write_study(folder, json.loads((folder / "flat_wall.json").read_text()), runs_dir)
    if text:
      print(text)
      print(f"(written to {folder / 'tables.md'})\n")
