"""Accuracy studies on the built-in synthetic endoscope: does the depth net learn, and do DeLightMono's terms help?

Every row of a study is a config file of ``configs/`` trained under the study's budget (the same data, resolution,
batch, steps, frame offsets and learning rate for every row), then scored on the test split exactly as ``delightmono
evaluate`` scores it. Each finished run writes one JSON, final once written:
``benchmarks/results/accuracy/<study>/<row>-seed<k>.json`` (config, git commit, machine and CPU, the data's sha256 per
part, wall time, the validation learning curve, the test evaluation: the 7 metrics overall and per quartile of
ground-truth illumination, the decomposition scores, pose ATE). A run that is interrupted resumes exactly from its
latest checkpoint in ``runs/accuracy/<study>/<row>-seed<k>`` when the command is given again, so a study can be spread
over sittings. Row 0 of every table, the flat wall, predicts each test frame's median ground-truth depth everywhere.

  python -m benchmarks.accuracy --study pilot [--rows NAME ...] [--seeds 0 1]   # train what is missing
  python -m benchmarks.accuracy --table                                          # tables and figures
"""
import argparse
import dataclasses
import functools
import hashlib
import json
import os
import pathlib
import platform
import sys
import time

import delightmono_jax  # noqa: F401  (XLA flags before JAX initialises)
import jax
import numpy as np

from delightmono_jax import config as config_lib
from delightmono_jax.data import build_dataset
from delightmono_jax.data.synthetic import render_dataset
from delightmono_jax.eval import evaluate, export
from delightmono_jax.train import data_setup, loop, run_info
from delightmono_jax.train.enhancer import train_sci
from delightmono_jax.train.final_eval import evaluate_test_split
from delightmono_jax.weights import enhancer_file

ROOT = pathlib.Path(__file__).resolve().parents[1]
RESULTS = ROOT / "benchmarks" / "results" / "accuracy"
RUNS = ROOT / "runs" / "accuracy"

# The data, fixed before the first comparison run: the laparoscopy preset and its seed, 48 sequences (32 train /
# 8 val / 8 test, four times the default dataset), split margin 3 for frame offsets up to +-3. The comparison
# studies render it without sensor noise: with the preset's noise the photometric loss of the ground-truth depth is
# within 0.2 % (offsets +-1) to 1.8 % (+-3) of a flat wall's, against 7.2 % and 32 % without noise
# (`python -m benchmarks.photometric_signal`); the pilot study shows what that does to the baseline.
NOISY = {"preset": "laparoscopy", "seed": 0, "split_margin": 3,
         "overrides": {"sequences": 48, "height": 128, "width": 160}}
NOISELESS = {**NOISY, "overrides": {**NOISY["overrides"], "shot_noise": 0.0, "read_noise": 0.0}}

# The budget every row of a study trains under (config overrides, `delightmono train` syntax).
BUDGET = ("data.height=128", "data.width=160", "train.batch_size=4", "train.log_every=25", "train.image_every=0",
          "train.checkpoint_every=100", "train.keep_checkpoints=2", "train.evaluate_test=false")


@dataclasses.dataclass(frozen=True)
class Row:
  name: str
  config: str                          # a file in configs/
  overrides: tuple[str, ...] = ()      # on top of the study's budget


@dataclasses.dataclass(frozen=True)
class Study:
  data: dict                           # NOISY or NOISELESS: render_dataset's arguments
  rows: tuple[Row, ...]
  seeds: tuple[int, ...]
  overrides: tuple[str, ...]           # the study's budget on top of BUDGET
  about: str


def _pilot_rows(offsets_and_rates) -> tuple[Row, ...]:
  base = ("train.max_steps=1000", "train.validate_every=250")
  return tuple(Row(f"offsets{o}_lr{lr}", "monodepth2_r18.py",
                   base + (f"data.frame_offsets=(0,-{o},{o})", f"optim.learning_rate={lr}"))
               for o, lr in offsets_and_rates)


# The comparison budget, fixed by the pilots before the first comparison run, the same for every row: the
# renderer's poses instead of the pose net (the pilot: from random weights the pose net learns nothing in 1000
# steps, not even given the true depth, while the depth net given the true poses halves the flat wall's abs_rel in
# 500; `python -m benchmarks.learnability`), frame offsets +-1 as in the paper, 1500 steps of batch 4 at 128x160
# (4.3 epochs of the 1408 training snippets), lr 1e-4 times 0.3 after 3 epochs (step 1056).
COMPARISON = ("train.pose_source=ground_truth", "data.frame_offsets=(0,-1,1)", "train.max_steps=1500",
              "train.validate_every=250", "optim.learning_rate=1e-4", "optim.decay_every_epochs=3")
ENHANCEMENTS = ("enhance_clahe", "enhance_lime", "enhance_sci")
# SCI's illumination network, trained once per study on the study's training frames at the budget's resolution
# (`delightmono train-enhancer` with these settings), then frozen for every seed of the row
SCI_TRAINING = {"steps": 500, "batch_size": 4, "seed": 0}
# L_dg off for the first 500 steps (the baseline's validation abs_rel is then 0.098-0.111), rising to its full
# weight over the next 250, at full weight for the last 750
DG_WARMUP = ("loss.degradation_start_step=500", "loss.degradation_ramp_steps=250")
ABLATIONS = ("ablation_no_pe_reflectance", "ablation_no_degradation", "ablation_no_reconstruction",
             "ablation_no_ratio")

STUDIES = {
    "main": Study(NOISELESS, (Row("monodepth2_r18", "monodepth2_r18.py"), Row("delightmono_r18", "delightmono_r18.py")),
                  (0, 1), COMPARISON, "the Monodepth2 baseline against DeLightMono (the paper's Tables 2 and 3)"),
    "ablations": Study(NOISELESS, tuple(Row(name, f"{name}.py") for name in ABLATIONS), (0,), COMPARISON,
                       "the paper's Table 3: the full model with one of its four terms off"),
    "enhancement": Study(NOISELESS, tuple(Row(name, f"{name}.py") for name in ENHANCEMENTS), (0, 1), COMPARISON,
                         "the paper's Table 1: the Monodepth2 baseline on frames enhanced by CLAHE, LIME or SCI"),
    "diagnosis": Study(NOISELESS, (Row("delightmono_wdg0.1", "delightmono_r18.py", ("loss.w_degradation=0.1",)),
                                   Row("delightmono_wdg0.01", "delightmono_r18.py", ("loss.w_degradation=0.01",)),
                                   Row("delightmono_dg_finest", "delightmono_r18.py",
                                       ("loss.degradation_scales=finest",)),
                                   Row("delightmono_dg_warmup", "delightmono_r18.py", DG_WARMUP),
                                   Row("delightmono_dg_two_sided", "delightmono_r18.py",
                                       ("loss.degradation_form=two_sided",)),
                                   Row("delightmono_dg_joint_stats", "delightmono_r18.py",
                                       ("loss.degradation_statistics=joint",)),
                                   Row("delightmono_wdg0.1_joint_stats", "delightmono_r18.py",
                                       ("loss.w_degradation=0.1", "loss.degradation_statistics=joint"))),
                       (0,), COMPARISON,
                       "why DeLightMono collapses here (RESULTS.md): the full model with L_dg weighted down, on the "
                       "finest scale only, switched on after the depth net has learnt, as the paper writes it "
                       "(no stop-gradient on the clean disparity), or with its clean target and degraded frames "
                       "normalised together (at weight 1 or 0.1)"),
    "convergence": Study(NOISELESS, (Row("monodepth2_r18_3000_steps", "monodepth2_r18.py", ("train.max_steps=3000",)),),
                         (4,), COMPARISON,
                         "has the baseline converged at the budget's 1500 steps? Seed 4 trained twice as long, the "
                         "same schedule (its first 1500 steps are the main study's seed 4)"),
    "pilot_noisy": Study(NOISY, _pilot_rows([(1, "1e-4")]), (0,), (),
                         "the baseline on the preset's noisy frames: does it learn at all?"),
    "pilot": Study(NOISELESS, _pilot_rows([(3, "1e-4"), (3, "1e-3"), (3, "3e-4")]), (0,), (),
                   "what the Monodepth2 baseline needs to learn (frame offsets, learning rate), before any "
                   "comparison run"),
}


def study_data(data: dict) -> str:
  """A study's dataset, rendered once into the project cache."""
  fields = data["overrides"]
  name = (f"{data['preset']}-{fields['height']}x{fields['width']}-seq{fields['sequences']}-seed{data['seed']}"
          + ("-noiseless" if fields.get("shot_noise") == 0 and fields.get("read_noise") == 0 else ""))
  out = data_setup.cache_dir() / "study" / name
  return str(render_dataset(out, preset=data["preset"], seed=data["seed"], split_margin=data["split_margin"],
                            progress=True, reuse=True, **fields))


@functools.lru_cache
def data_digests(root: str) -> dict:
  """sha256 of a dataset's files by kind (each sequence's ``rgb/``, ``depth/``, ``maps/``, ``poses.npy`` ... together;
  files at the top by name): two runs' data compared part by part, since the same preset and seed rendered on another
  CPU can differ in the last bits."""
  hashes = {}
  for file in sorted(p for p in pathlib.Path(root).rglob("*") if p.is_file()):
    parts = file.relative_to(root).parts
    kind = parts[1] if len(parts) > 1 else parts[0]
    hashes.setdefault(kind, hashlib.sha256()).update("/".join(parts).encode() + b"\0" + file.read_bytes())
  return {kind: h.hexdigest() for kind, h in sorted(hashes.items())}


def sci_enhancer(cfg: config_lib.Config, data: str, folder: pathlib.Path) -> tuple[str, dict]:
  """The study's SCI file (``folder/sci_enhancer.npz``), trained on ``data``'s training frames if it is not there
  yet -> (its path, its meta)."""
  out = folder / "sci_enhancer.npz"
  if not out.is_file():
    dataset = build_dataset("synthetic", data, "train", cfg.data.height, cfg.data.width, frame_offsets=(0,),
                            ground_truth=False)
    started = time.perf_counter()
    variables, losses = train_sci(dataset, **SCI_TRAINING)
    folder.mkdir(parents=True, exist_ok=True)
    enhancer_file.save(out, variables, {"method": "sci", "data": data, "split": "train", "frames": len(dataset),
                                        "height": cfg.data.height, "width": cfg.data.width, **SCI_TRAINING,
                                        "loss_first": losses[0], "loss_last50": float(np.mean(losses[-50:])),
                                        "wall_seconds": time.perf_counter() - started})
  return str(out), enhancer_file.load(out)[1]


def row_config(study: Study, row: Row, seed: int) -> config_lib.Config:
  cfg = config_lib.load_config(str(ROOT / "configs" / row.config),
                               (*BUDGET, *study.overrides, *row.overrides, f"train.seed={seed}"))
  return dataclasses.replace(cfg, name=row.name)


SIMD_FLAGS = ("sse4_2", "avx", "avx2", "fma", "avx512f", "avx512_bf16", "amx_tile")


def cpu_description(cpuinfo: pathlib.Path = pathlib.Path("/proc/cpuinfo")) -> dict:
  """The CPU's model name and which of ``SIMD_FLAGS`` it has (Linux; empty elsewhere). XLA compiles for the
  instructions it finds, so a float32 run's numbers can differ from one CPU model to another."""
  if not cpuinfo.is_file():
    return {}
  fields = dict(line.split(":", 1) for line in cpuinfo.read_text().splitlines() if ":" in line)
  fields = {k.strip(): v.strip() for k, v in fields.items()}
  flags = set(fields.get("flags", "").split())
  return {"cpu_model": fields.get("model name", ""), "simd": [f for f in SIMD_FLAGS if f in flags]}


def machine() -> dict:
  return {"platform": platform.platform(), "processor": platform.processor() or platform.machine(),
          **cpu_description(), "cpus": os.cpu_count(), "python": platform.python_version(),
          "jax": jax.__version__, "devices": [str(d) for d in jax.devices()]}


def learning_curve(workdir: pathlib.Path) -> tuple[list, list]:
  """(validations, training losses) from the run's metrics.jsonl, the last record of each step winning (a resumed
  run logs again the steps after its checkpoint)."""
  val, train = {}, {}
  for line in (workdir / "metrics.jsonl").read_text().splitlines():
    record = json.loads(line)
    if "val/loss" in record:
      val[record["step"]] = {k: v for k, v in record.items() if k == "step" or k.startswith("val/")}
    elif "loss" in record:
      train[record["step"]] = {k: record[k] for k in record if k == "step" or k.startswith("loss")}
  return [val[s] for s in sorted(val)], [train[s] for s in sorted(train)]


def _wall_clock(workdir: pathlib.Path, seconds: float = 0.0) -> float:
  """Adds ``seconds`` to the run's wall time over all sittings (``workdir/wall_seconds``); -> the total."""
  file = workdir / "wall_seconds"
  total = (float(file.read_text()) if file.is_file() else 0.0) + seconds
  workdir.mkdir(parents=True, exist_ok=True)
  file.write_text(f"{total:.1f}\n")
  return total


def run_row(name: str, study: Study, row: Row, seed: int, data: str, results=RESULTS, runs=RUNS,
            networks=None) -> pathlib.Path:
  """Trains (or resumes) one row and seed, scores it on the test split and writes its JSON; -> the JSON's path."""
  out = results / name / f"{row.name}-seed{seed}.json"
  if out.is_file():
    print(f"{out.relative_to(results.parent)} exists: kept")
    return out
  cfg = row_config(study, row, seed)
  enhancer = None
  if cfg.data.enhance == "sci":
    path, enhancer = sci_enhancer(cfg, data, runs / name)
    cfg = dataclasses.replace(cfg, data=dataclasses.replace(cfg.data, sci_weights=path))
  workdir = runs / name / f"{row.name}-seed{seed}"
  resume = (workdir / "checkpoints").is_dir() and any(p.name.isdigit() for p in (workdir / "checkpoints").iterdir())
  print(f"\n== {name}/{row.name} seed {seed} ({'resuming' if resume else 'new'}) in {workdir}")
  started = time.perf_counter()
  try:
    result = loop.train(cfg, workdir, data_path=data, resume=resume, networks=networks)
  finally:
    wall = _wall_clock(workdir, time.perf_counter() - started)
  started = time.perf_counter()
  report = evaluate_test_split(result, data)
  eval_seconds = time.perf_counter() - started
  validations, losses = learning_curve(workdir)
  commits = run_info.training_commits(workdir) or [run_info.code_commit()]   # what trained, resumes included
  record = {"study": name, "row": row.name, "config_file": f"configs/{row.config}", "seed": seed,
            "overrides": [*BUDGET, *study.overrides, *row.overrides, f"train.seed={seed}"],
            "config": config_lib.to_dict(cfg), "data": {**study.data, "path": data, "sha256": data_digests(data)},
            "commit": commits[-1], "training_commits": commits, "evaluation_commit": run_info.code_commit(),
            "machine": machine(), "steps": int(jax.device_get(result.state.step)),
            "wall_seconds": {"training": wall, "test_evaluation": eval_seconds},
            "skipped_steps": result.skipped_steps, "learning_curve": validations, "training_losses": losses,
            **({"sci_enhancer": enhancer} if enhancer else {}), "test": report}
  export.write_json(out, record)
  print(f"wrote {out}")
  return out


class _FlatWall:
  """Predicts a constant disparity: the protocol's per-frame median scaling makes it each frame's median
  ground-truth depth. Reflectance = the image and light = 1 give the decomposition scores of doing nothing."""

  def __call__(self, images):
    images = np.asarray(images, np.float32) / (255.0 if np.asarray(images).dtype == np.uint8 else 1.0)
    ones = np.ones(images.shape[:3] + (1,), np.float32)
    return {"disp": ones, "depth": ones, "reflectance": images, "light": ones}


def flat_wall(name: str, study: Study, data: str, results=RESULTS) -> dict:
  """Row 0 of a study: its test split scored for a flat wall at each frame's median depth (written once)."""
  out = results / name / "flat_wall.json"
  if out.is_file():
    return json.loads(out.read_text())
  cfg = row_config(study, study.rows[0], 0)
  report = evaluate.evaluate_model(cfg, _FlatWall(), data=data, split="test", dataset="synthetic", batch_size=8,
                                   pose=False, checkpoint="flat wall")
  print(evaluate.summary(report))
  record = {"study": name, "row": "flat_wall", "data": {**study.data, "path": data, "sha256": data_digests(data)},
            "commit": run_info.code_commit(), "test": report}
  export.write_json(out, record)
  return record


def main(argv=None) -> int:
  parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
  parser.add_argument("--study", choices=sorted(STUDIES), help="train and score the study's missing runs")
  parser.add_argument("--rows", nargs="*", help="only these rows of the study")
  parser.add_argument("--seeds", nargs="*", type=int, help="only these seeds (default: the study's)")
  parser.add_argument("--table", action="store_true", help="tables and figures from the JSONs present")
  args = parser.parse_args(argv)
  if not args.study and not args.table:
    parser.error("give --study NAME and/or --table")
  if args.study:
    study = STUDIES[args.study]
    data = study_data(study.data)
    flat_wall(args.study, study, data)
    unknown = set(args.rows or ()) - {r.name for r in study.rows}
    if unknown:
      parser.error(f"--rows: {sorted(unknown)} not in study {args.study!r} ({[r.name for r in study.rows]})")
    for seed in args.seeds if args.seeds is not None else study.seeds:
      for row in study.rows:
        if not args.rows or row.name in args.rows:
          run_row(args.study, study, row, seed, data)
  if args.table:
    from benchmarks import accuracy_report
    accuracy_report.write_all(RESULTS, RUNS)
  return 0


if __name__ == "__main__":
  sys.exit(main())
