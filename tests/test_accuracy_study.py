"""benchmarks/accuracy.py end to end on a tiny dataset: a run's JSON, its exact resume, the flat-wall row, tables."""
import json

import cv2
import numpy as np
import pytest

from benchmarks import accuracy, accuracy_report
from tests import data_trees

TINY = ("data.height=32", "data.width=32", "train.batch_size=2", "train.max_steps=4", "train.validate_every=2",
        "train.checkpoint_every=2", "train.val_max_batches=1", "train.log_every=1")


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
  return str(data_trees.make_synthetic(str(tmp_path_factory.mktemp("synthetic")), sequences=2, frames=8, height=32,
                                       width=32))


def _study(*overrides):
  return accuracy.Study(accuracy.NOISELESS, (accuracy.Row("monodepth2_r18", "monodepth2_r18.py"),), (0,),
                        TINY + overrides, "test")


def test_flat_wall_row_is_the_median_depth_everywhere(dataset, tmp_path):
  record = accuracy.flat_wall("s", _study(), dataset, results=tmp_path)
  # data_trees' depth is constant per frame: a flat wall at the median is exact
  assert record["test"]["depth"]["metrics"]["abs_rel"] == pytest.approx(0.0, abs=1e-6)
  assert json.loads((tmp_path / "s" / "flat_wall.json").read_text())["row"] == "flat_wall"


@pytest.mark.slow
def test_an_interrupted_study_run_resumes_writes_its_json_once_and_tables_follow(dataset, tmp_path, monkeypatch):
  study = _study()
  results, runs = tmp_path / "results", tmp_path / "runs"
  progress = accuracy.loop.Logger.progress

  def interrupt_at_step_3(self, step, *args):
    if step == 3:
      raise KeyboardInterrupt
    progress(self, step, *args)

  monkeypatch.setattr(accuracy.loop.Logger, "progress", interrupt_at_step_3)
  with pytest.raises(KeyboardInterrupt):
    accuracy.run_row("s", study, study.rows[0], 0, dataset, results, runs)
  assert not (results / "s").exists() and (runs / "s" / "monodepth2_r18-seed0" / "checkpoints" / "3").is_dir()
  monkeypatch.setattr(accuracy.loop.Logger, "progress", progress)
  path = accuracy.run_row("s", study, study.rows[0], 0, dataset, results, runs)
  record = json.loads(path.read_text())
  assert record["steps"] == 4 and record["seed"] == 0 and record["config"]["train"]["max_steps"] == 4
  assert [c["step"] for c in record["learning_curve"]] == [2, 4]
  assert [c["step"] for c in record["training_losses"]] == [1, 2, 3, 4]
  assert set(record["test"]["depth"]["metrics"]) == {"abs_rel", "sq_rel", "rmse", "rmse_log", "a1", "a2", "a3"}
  assert len(record["test"]["illumination_strata"]["bins"]) == 4 and "pose" in record["test"]
  assert record["wall_seconds"]["training"] > 0
  # the same command again keeps the finished run's JSON as it is
  before = path.read_bytes()
  accuracy.run_row("s", study, study.rows[0], 0, dataset, results, runs)
  assert path.read_bytes() == before
  accuracy.flat_wall("s", study, dataset, results=results)
  accuracy_report.write_all(results)
  tables = (results / "s" / "tables.md").read_text()
  abs_rel = record["test"]["depth"]["metrics"]["abs_rel"]
  assert np.isfinite(abs_rel) and f"| monodepth2_r18 | 1 | {abs_rel:.4f} |" in tables and "flat wall" in tables
  assert (results / "s" / "quartiles.png").stat().st_size > 0 and (results / "s" / "curves.png").is_file()
  # the enhancement study's figure: the baseline's error map, the other rows' enhanced frames without checkpoints
  (runs / "main").mkdir()
  (runs / "main" / "monodepth2_r18-seed0").symlink_to(runs / "s" / "monodepth2_r18-seed0")
  figure = tmp_path / "dark.png"
  assert not accuracy_report.enhancement_figure(runs, dataset, figure, finished=set())   # no finished run: no map
  assert accuracy_report.enhancement_figure(runs, dataset, figure, finished={"monodepth2_r18"})
  image = cv2.imread(str(figure))
  assert image.shape == (64, 128, 3)
  assert image[32:, 96:].std() == 0 and image[:32, 96:].std() == 0      # SCI: no file, no checkpoint: grey
  assert image[:32, 32:64].std() > 0                                     # CLAHE needs no checkpoint


def _record(row, enhance=None, abs_rel=0.1, seed=0):
  """A run's JSON; enhance None: one written before data.enhance existed, as the main study's are."""
  metrics = {"abs_rel": abs_rel, "sq_rel": 1.0, "rmse": 10.0, "rmse_log": 0.1, "a1": 0.9, "a2": 0.99, "a3": 1.0}
  return {"row": row, "seed": seed, "config": {"data": {} if enhance is None else {"enhance": enhance}},
          "test": {"depth": {"metrics": metrics},
                   "illumination_strata": {"bins": [{"metrics": {**metrics, "abs_rel": 2 * abs_rel}}]}},
          "learning_curve": [{"step": 2, "val/abs_rel": abs_rel}]}


def test_the_enhancement_table_has_the_paper_s_table_1_rows_and_columns():
  rows = {"monodepth2_r18": [_record("monodepth2_r18", abs_rel=0.10, seed=s) for s in (0, 1)],
          "enhance_clahe": [_record("enhance_clahe", "clahe", 0.09)],
          "delightmono_r18": [_record("delightmono_r18", abs_rel=0.2)]}
  lines = accuracy_report.enhancement_table(rows).splitlines()
  assert lines[0].startswith("| method | seeds | Abs Rel | Sq Rel | δ<1.25 | δ<1.25² | Abs Rel (darkest)")
  assert lines[2].startswith("| Monodepth2 | 2 | 0.1000 ± 0.0000 |")
  assert lines[3].startswith("| CLAHE | 1 | 0.0900 | 1.0000 | 0.9000 | 0.9900 | 0.1800 |")
  assert lines[4].startswith("| DeLightMono | 1 | 0.2000 |")


def test_tables_regenerated_without_checkpoints_keep_the_committed_figures(tmp_path):
  folder = tmp_path / "enhancement"
  folder.mkdir()
  for record in (_record("monodepth2_r18"), _record("enhance_clahe", "clahe", 0.09)):
    (folder / f"{record['row']}-seed0.json").write_text(json.dumps(record))
  reference = _record("flat_wall", abs_rel=0.2)
  assert "dark_frame.png" not in accuracy_report.write_study(folder, reference)
  for figure in ("dark_frame.png", "qualitative.png"):   # drawn at an earlier sitting, when the checkpoints were there
    (folder / figure).write_bytes(b"png")
  tables = accuracy_report.write_study(folder, reference)
  assert "](dark_frame.png)" in tables and "](qualitative.png)" in tables
  assert (folder / "dark_frame.png").read_bytes() == b"png" and (folder / "tables.md").read_text() == tables


def test_the_sci_row_trains_its_enhancer_once_per_study(dataset, tmp_path, monkeypatch):
  from delightmono_jax.models import sci
  from delightmono_jax.train.enhancer import estimator_variables
  calls = []

  def fake_training(data, **settings):
    calls.append(settings)
    return estimator_variables(sci.init_sci(0, data.height, data.width)), [2.0, 1.0]

  monkeypatch.setattr(accuracy, "train_sci", fake_training)
  cfg = accuracy.row_config(_study(), accuracy.Row("enhance_sci", "enhance_sci.py"), 0)
  path, meta = accuracy.sci_enhancer(cfg, dataset, tmp_path / "s")
  assert calls == [accuracy.SCI_TRAINING] and meta["height"] == 32 and meta["loss_first"] == 2.0
  assert accuracy.sci_enhancer(cfg, dataset, tmp_path / "s") == (path, meta) and len(calls) == 1


def test_each_row_is_paired_with_the_baseline_run_of_the_same_seed():
  rows = {"monodepth2_r18": [_record("monodepth2_r18", abs_rel=a, seed=s) for s, a in ((0, 0.10), (1, 0.08))],
          "delightmono_r18": [_record("delightmono_r18", abs_rel=a, seed=s) for s, a in ((0, 0.09), (1, 0.092),
                                                                                         (2, 0.01))],
          "enhance_clahe": [_record("enhance_clahe", "clahe", 0.2, seed=3)]}   # no baseline seed 3: no pair
  lines = accuracy_report.paired_table(rows).splitlines()
  assert len(lines) == 3   # the header, its rule and the one row with pairs; seed 2 has no baseline run
  # the changes' standard deviation: |-10 - 15| / sqrt(2) = 17.7; the 95 % interval of the mean, t(0.975, 1 dof) =
  # 12.706 times 17.68 / sqrt(2) = 158.8 either side; one pair of two lower: as even as two pairs can be, p 1; two
  # pairs always correlate +-1, so no r
  assert lines[2] == ("| delightmono_r18 | seed 0: -10.0 %, seed 1: +15.0 % | +2.5 ± 17.7 %, CI -156.3 to +161.3 "
                      "| 1 of 2, p 1 | - | seed 0: -10.0 %, seed 1: +15.0 % | +2.5 ± 17.7 %, CI -156.3 to +161.3 "
                      "| 1 of 2, p 1 | - |")
  single = accuracy_report.paired_table({k: rows[k][:1] for k in ("monodepth2_r18", "delightmono_r18")})
  assert single.splitlines()[2].split(" | ")[2] == "-10.0 %"   # one pair: no spread
  assert accuracy_report.paired_table({"enhance_clahe": rows["enhance_clahe"]}) == ""


def test_the_pairs_correlation_says_whether_a_row_s_seeds_follow_the_baseline_s():
  baseline = [0.10, 0.08, 0.09]
  assert accuracy_report.pairs_correlation([0.10, 0.06, 0.08], baseline) == "+1.00"   # 2x - 0.1: a line rising
  assert accuracy_report.pairs_correlation([0.07, 0.11, 0.09], baseline) == "-1.00"   # 0.17 - x: falling
  # centred, the baseline is 0.01 (1, -1, 0) and this row 0.01 (1, 0, -1): r = 1 / (sqrt(2) sqrt(2)) = 0.5
  assert accuracy_report.pairs_correlation([0.10, 0.09, 0.08], baseline) == "+0.50"
  assert accuracy_report.pairs_correlation([0.10, 0.09], baseline[:2]) == "-"


def test_the_sign_test_counts_the_pairs_as_one_sided_as_these():
  # all 4 of 4 lower: 2 * (1/2)^4; 4 of 5: 2 * (1 + 5) / 32; ties are left out, so 3 of 3 lower and one tie: 2 / 8
  assert accuracy_report.sign_test_p([-1, -2, -3, -4]) == 0.125
  assert accuracy_report.sign_test_p([-1, -2, -3, -4, 5]) == accuracy_report.sign_test_p([1, 2, 3, 4, -5]) == 0.375
  assert accuracy_report.sign_test_p([-1, -2, -3, 0.0]) == 0.25
  assert accuracy_report.sign_test_p([-1, 1]) == 1.0


def test_the_machine_record_names_the_cpu_model_and_its_simd_instructions(tmp_path):
  cpuinfo = tmp_path / "cpuinfo"
  core = "processor\t: {}\nmodel name\t: AMD EPYC 9B14\nflags\t\t: fpu sse4_2 avx avx2 fma avx512f avx512vl\n\n"
  cpuinfo.write_text(core.format(0) + core.format(1))
  assert accuracy.cpu_description(cpuinfo) == {"cpu_model": "AMD EPYC 9B14",
                                               "simd": ["sse4_2", "avx", "avx2", "fma", "avx512f"]}
  assert accuracy.cpu_description(tmp_path / "absent") == {}


def test_the_data_digests_tell_which_part_of_a_dataset_differs(tmp_path):
  for root in (tmp_path / "a", tmp_path / "b"):
    for kind, name in (("rgb", "000.png"), ("depth", "000.npy")):
      (root / "seq_000" / kind).mkdir(parents=True)
      (root / "seq_000" / kind / name).write_bytes(b"frame")
    (root / "seq_000" / "poses.npy").write_bytes(b"poses")
    (root / "manifest.json").write_text("{}")
  same = accuracy.data_digests(str(tmp_path / "a"))
  assert set(same) == {"rgb", "depth", "poses.npy", "manifest.json"}
  assert accuracy.data_digests(str(tmp_path / "b")) == same
  (tmp_path / "b" / "seq_000" / "rgb" / "000.png").write_bytes(b"framf")   # one byte off
  (tmp_path / "b" / "seq_000" / "depth" / "000.npy").rename(tmp_path / "b" / "seq_000" / "depth" / "001.npy")
  changed = accuracy.data_digests.__wrapped__(str(tmp_path / "b"))
  assert {k for k in same if changed[k] != same[k]} == {"rgb", "depth"}   # a renamed file counts too
