"""`delightmono evaluate --pred-disps`: saved predictions scored as a model's own, on test_eval_cli's hand-written
synthetic split with the tiny networks; and the command's checks of what it is given."""
import argparse
import json
import re

import jax
import numpy as np
import pytest

from delightmono_jax import models
from delightmono_jax.eval import evaluate, evaluate_cli, inference
from tests import train_fixtures
from tests.test_eval_cli import synthetic_dataset

FRAMES = 3
SAME = ("depth", "illumination_strata", "flat_wall")   # what a model's report and its predictions' report share


@pytest.fixture(scope="module")
def root(tmp_path_factory):
  return synthetic_dataset(tmp_path_factory.mktemp("external") / "synth", frames=FRAMES)


@pytest.fixture(scope="module")
def tiny():
  cfg, networks, variables = train_fixtures.tiny_setup()
  return cfg, networks, variables


@pytest.fixture(scope="module")
def scored(root, tiny):
  """The model's report from evaluate_model and the disparities it scored [FRAMES, h, w, 1], in split order."""
  cfg, networks, variables = tiny
  apply = inference.inference_fn(networks, cfg.model)
  seen = []

  def recording(images):
    outputs = jax.device_get(apply(variables, images))
    seen.append(outputs["disp"])
    return outputs

  # batch 2: the last batch is padded at its end, so the first FRAMES recorded are the split's frames
  report = evaluate.evaluate_model(cfg, recording, data=str(root), dataset="synthetic", batch_size=2)
  disps = np.concatenate(seen)[:FRAMES]
  assert disps.shape == (FRAMES, train_fixtures.H, train_fixtures.W, 1) and "decomposition" in report
  return report, disps


def external(path, root, **kwargs):
  return evaluate.evaluate_predictions(str(path), data=str(root), dataset="synthetic", batch_size=2, **kwargs)


def parse(*argv):
  parser = argparse.ArgumentParser()
  evaluate_cli.add_arguments(parser)
  return parser.parse_args([str(a) for a in argv])


def assert_same_metrics(report, expected, rtol=1e-5):
  for name, value in expected["depth"]["metrics"].items():
    assert report["depth"]["metrics"][name] == pytest.approx(value, rel=rtol, abs=1e-7), name
  assert report["depth"]["num_frames"] == expected["depth"]["num_frames"] == FRAMES


@pytest.mark.parametrize("form", ["file", "file_with_channel", "folder"])
def test_a_models_saved_disparities_score_as_the_model(tmp_path, root, scored, form):
  report, disps = scored
  if form == "folder":
    path = tmp_path / "disps"
    path.mkdir()
    for i, disp in enumerate(disps):
      np.save(path / f"{i:06d}.npy", disp[..., 0])
    (path / "notes.txt").write_text("not a prediction")
  else:
    path = tmp_path / "disps.npy"
    np.save(path, disps if form == "file_with_channel" else disps[..., 0])
  saved = external(path, root)
  for key in SAME:
    assert saved[key] == report[key], key
  assert saved["predictions"] == str(path) and saved["pred_kind"] == "disp" and saved["dataset"] == "synthetic"
  assert "decomposition" not in saved and "pose" not in saved


def test_depths_score_as_their_inverse_disparities(tmp_path, root, scored):
  report, disps = scored
  np.save(tmp_path / "depths.npy", 1.0 / disps[..., 0])
  assert_same_metrics(external(tmp_path / "depths.npy", root, pred_kind="depth"), report)


@pytest.mark.parametrize("scale", [1e-3, 37.5])
def test_median_scaling_makes_the_disparitys_scale_irrelevant(tmp_path, root, scored, scale):
  report, disps = scored
  np.save(tmp_path / "disps.npy", scale * disps[..., 0])
  saved = external(tmp_path / "disps.npy", root)
  assert saved["depth"]["protocol"]["scaling"] == "median"
  assert_same_metrics(saved, report)
  assert saved["depth"]["scale_ratios"]["median"] == pytest.approx(scale * report["depth"]["scale_ratios"]["median"],
                                                                    rel=1e-5)


def test_predictions_at_the_ground_truths_resolution_the_ground_truth_itself_scores_perfectly(tmp_path, root):
  gts = np.stack([np.load(root / "seq_000" / "depth" / f"{i:06d}.npy") for i in range(FRAMES)])
  assert gts.shape == (FRAMES, 48, 60) and (gts == 0).any()
  path = tmp_path / "gt_depths"
  path.mkdir()
  for i, gt in enumerate(gts):
    np.save(path / f"{i:06d}.npy", np.where(gt > 0, gt, 1.0)[..., None])
  metrics = external(path, root, pred_kind="depth")["depth"]["metrics"]
  assert metrics["abs_rel"] == pytest.approx(0.0, abs=1e-6) and metrics["rmse"] == pytest.approx(0.0, abs=1e-4)
  assert metrics["a1"] == 1.0


def test_the_command_line_scores_predictions_and_writes_the_reports(tmp_path, root, scored):
  report, disps = scored
  np.save(tmp_path / "disps.npy", disps[..., 0])
  prefix = tmp_path / "report"
  assert evaluate_cli.run(parse("--pred-disps", tmp_path / "disps.npy", "--data", root, "--dataset", "synthetic",
                                "--batch-size", 3, "--out", prefix)) == 0
  saved = json.loads((tmp_path / "report.json").read_text())
  assert saved["depth"]["metrics"] == pytest.approx(report["depth"]["metrics"], rel=1e-12)
  assert saved["predictions"] == str(tmp_path / "disps.npy") and saved["pred_kind"] == "disp"
  assert (tmp_path / "report.csv").read_text().splitlines()[1].startswith("mean,")


def test_the_command_lines_flip_tta_scores_the_flip_combination(tmp_path, root, tiny, monkeypatch):
  cfg, networks, variables = tiny
  monkeypatch.setattr(models, "build_networks", lambda model_cfg, remat="none": networks)
  monkeypatch.setattr(inference, "_restore", lambda checkpoint: (cfg, variables))
  prefix = tmp_path / "tta"
  assert evaluate_cli.run(parse("--checkpoint", "ckpt", "--flip-tta", "--data", root, "--no-pose", "--batch-size", 3,
                                "--out", prefix)) == 0
  saved = json.loads((tmp_path / "tta.json").read_text())
  assert saved["flip_tta"] is True and saved["checkpoint"] == "ckpt"
  expected = evaluate.evaluate_model(cfg, inference.make_predictor(cfg, variables, flip_tta=True), data=str(root),
                                         batch_size=3)
  plain = evaluate.evaluate_model(cfg, inference.make_predictor(cfg, variables), data=str(root), batch_size=3)
  assert saved["depth"]["metrics"] == pytest.approx(expected["depth"]["metrics"], rel=1e-12)
  assert saved["depth"]["metrics"]["abs_rel"] != pytest.approx(plain["depth"]["metrics"]["abs_rel"], rel=1e-6)
  assert expected["flip_tta"] is False and plain["flip_tta"] is False   # evaluate_model records what it is told


def test_read_predictions_takes_a_folders_files_in_sorted_name_order(tmp_path):
  for name, value in (("10", 3.0), ("02", 2.0), ("01", 1.0)):
    np.save(tmp_path / f"frame_{name}.npy", np.full((4, 6, 1), value, np.float32))
  maps, names = evaluate.read_predictions(str(tmp_path))
  assert names == [str(tmp_path / f"frame_{n}.npy") for n in ("01", "02", "10")]
  assert [m.shape for m in maps] == [(4, 6)] * 3 and [float(m[0, 0]) for m in maps] == [1.0, 2.0, 3.0]


def test_a_wrong_count_names_the_file_and_both_counts(tmp_path, root, scored):
  _, disps = scored
  path = tmp_path / "short.npy"
  np.save(path, disps[:2, ..., 0])
  with pytest.raises(ValueError, match=re.escape(f"--pred-disps '{path}': 2 predictions, but split 'test' of {root} "
                                                 f"has {FRAMES} frames")):
    external(path, root)


@pytest.mark.parametrize("bad", [np.nan, -1.0, 0.0, np.inf])
def test_a_value_that_is_not_finite_and_positive_names_the_file_and_frame(tmp_path, root, scored, bad):
  _, disps = scored
  disps = disps[..., 0].copy()
  disps[1, 3, 5] = bad
  np.save(tmp_path / "bad.npy", disps)
  split_line = f"{root / 'splits' / 'test_files.txt'}:2"
  with pytest.raises(ValueError, match=re.escape(f"{tmp_path / 'bad.npy'}[1] ({split_line}): 1 of "
                                                 f"{disps[1].size} values are not finite and positive")):
    external(tmp_path / "bad.npy", root)
  folder = tmp_path / "bad"
  folder.mkdir()
  with np.errstate(divide="ignore"):
    for i, disp in enumerate(disps):
      np.save(folder / f"{i:06d}.npy", 1.0 / disp)
  with pytest.raises(ValueError, match=re.escape(f"{folder / '000001.npy'} ({split_line})") + ".*a saved depth"):
    external(folder, root, pred_kind="depth")


def test_predictions_of_the_wrong_rank_are_errors(tmp_path, root):
  np.save(tmp_path / "flat.npy", np.ones((FRAMES, 32), np.float32))
  with pytest.raises(ValueError, match=r"flat.npy'.*shape \(3, 32\), expected \[N, h, w\] or \[N, h, w, 1\]"):
    external(tmp_path / "flat.npy", root)
  np.save(tmp_path / "rgb.npy", np.ones((FRAMES, 32, 32, 3), np.float32))
  with pytest.raises(ValueError, match=re.escape(f"{tmp_path / 'rgb.npy'}[0]: shape (32, 32, 3), expected one "
                                                 "prediction [h, w] or [h, w, 1]")):
    external(tmp_path / "rgb.npy", root)
  folder = tmp_path / "folder"
  folder.mkdir()
  np.save(folder / "000000.npy", np.ones(32, np.float32))
  with pytest.raises(ValueError, match=re.escape(f"{folder / '000000.npy'}: shape (32,)")):
    external(folder, root)
  (tmp_path / "empty").mkdir()
  with pytest.raises(ValueError, match="the folder holds no .npy file"):
    external(tmp_path / "empty", root)
  with pytest.raises(ValueError, match="expected a FILE.npy or a folder of .npy files"):
    external(tmp_path / "disps.txt", root)


def test_an_unreadable_or_pickled_prediction_file_is_named(tmp_path, root):
  (tmp_path / "junk.npy").write_bytes(b"not an array")
  with pytest.raises(ValueError, match=re.escape(f"--pred-disps '{tmp_path / 'junk.npy'}' cannot be read as a .npy")):
    external(tmp_path / "junk.npy", root)
  folder = tmp_path / "folder"
  folder.mkdir()
  np.save(folder / "000000.npy", np.ones((32, 32), np.float32))
  np.save(folder / "000001.npy", np.array([{"code": "pickled"}], dtype=object))
  with pytest.raises(ValueError, match=re.escape(f"--pred-disps prediction '{folder / '000001.npy'}' cannot be read "
                                                 "as a .npy array (Object arrays cannot be loaded")):
    external(folder, root)


def test_the_command_line_refuses_what_it_cannot_score(tmp_path, root, scored):
  _, disps = scored
  path = tmp_path / "disps.npy"
  np.save(path, disps[..., 0])
  with pytest.raises(ValueError, match=r"name the dataset kind \(--dataset, one of folder, hamlyn, scared"):
    evaluate_cli.run(parse("--pred-disps", path, "--data", root))
  for flags, named in ((["--checkpoint", "ckpt"], "--checkpoint"), (["--flip-tta"], "--flip-tta"),
                       (["--pose"], "--pose"), (["--checkpoint", "ckpt", "--flip-tta"], "--checkpoint, --flip-tta")):
    with pytest.raises(ValueError, match=f"--pred-disps scores the saved predictions alone; {named} would score"):
      evaluate_cli.run(parse("--pred-disps", path, "--data", root, "--dataset", "synthetic", *flags))
  with pytest.raises(ValueError, match="nothing to score: give --checkpoint"):
    evaluate_cli.run(parse("--data", root))
  with pytest.raises(ValueError, match="--pred-kind depth: says what --pred-disps holds, but no --pred-disps"):
    evaluate_cli.run(parse("--data", root, "--checkpoint", "ckpt", "--pred-kind", "depth"))
  with pytest.raises(SystemExit):
    parse("--pred-disps", path, "--data", root, "--pred-kind", "inverse")
  with pytest.raises(ValueError, match=r"--pred-kind 'inverse'"):
    external(path, root, pred_kind="inverse")
  with pytest.raises(ValueError, match=r"--dataset 'kitti': evaluation needs ground truth"):
    evaluate.evaluate_predictions(str(path), data=str(root), dataset="kitti")
