"""`delightmono predict` / `evaluate` end to end on tiny inputs, with a model from ``models.init_variables``."""
import argparse
import dataclasses
import json
import os
import threading

import cv2
import jax
import numpy as np
import pytest

from delightmono_jax import config, models
from delightmono_jax import progress as progress_lib
from delightmono_jax.data import image_io
from delightmono_jax.eval import export, inference, predict_cli
from delightmono_jax.eval import predict as predict_lib

HEIGHT, WIDTH = 64, 64


@pytest.fixture(scope="module")
def model():
  cfg = config.Config()
  cfg = dataclasses.replace(cfg, data=dataclasses.replace(cfg.data, height=HEIGHT, width=WIDTH))
  variables = models.init_variables(models.build_networks(cfg.model), jax.random.key(0), HEIGHT, WIDTH)
  return cfg, variables, inference.make_predictor(cfg, variables)


def frames_folder(path, n=3, size=(48, 60), intrinsics=True):
  path.mkdir()
  rng = np.random.default_rng(0)
  for i in range(n):
    image_io.write_rgb(str(path / f"{i:06d}.png"), rng.integers(0, 256, size + (3,), dtype=np.uint8))
  if intrinsics:
    image_io.write_intrinsics_json(str(path / "intrinsics.json"), np.array([[0.82, 0, 0.5], [0, 1.02, 0.5], [0, 0, 1]]),
                                   size[0], size[1])
  return path


def parse(argv):
  parser = argparse.ArgumentParser()
  predict_cli.add_arguments(parser)
  return parser.parse_args(["--checkpoint", "injected", *argv])


def _upsampled_depth(disp, height, width):
  """Monodepth2's test_simple.py: the disparity resized bilinearly (half-pixel centres, no antialiasing), then
  inverted; here with jax.image.resize, an implementation independent of predict's."""
  return 1.0 / np.asarray(jax.image.resize(disp, (height, width, 1), "linear", antialias=False))[..., 0]


def test_predict_folder_writes_every_file_at_the_inputs_resolution(tmp_path, model):
  cfg, _, predictor = model
  folder = frames_folder(tmp_path / "frames")
  out = tmp_path / "out"
  assert predict_cli.predict(parse(["--input", str(folder), "--out", str(out), "--video-out", "--batch-size", "3",
                                    "--outputs", "depth,reflectance,illumination,ply"]), cfg, predictor) == 0
  names = ["000000", "000001", "000002"]
  for sub, ext in (("depth", "npy"), ("depth_png", "png"), ("depth_color", "png"), ("reflectance", "png"),
                   ("illumination", "png"), ("ply", "ply"), ("montage", "png")):
    assert sorted(os.listdir(out / sub)) == [f"{n}.{ext}" for n in names], sub
  assert (out / "COMPLETE").is_file() and (out / "montage.mp4").stat().st_size > 0
  assert not [p for p in tmp_path.iterdir() if ".partial" in p.name]
  originals = [image_io.read_rgb(str(folder / f"{n}.png")) for n in names]
  expected = predictor(np.stack([image_io.resize(f, HEIGHT, WIDTH) for f in originals]))
  for i, name in enumerate(names):
    depth = np.load(out / "depth" / f"{name}.npy")
    assert depth.dtype == np.float32 and depth.shape == (48, 60)
    np.testing.assert_allclose(depth, _upsampled_depth(expected["disp"][i], 48, 60), rtol=1e-4)
    png = cv2.imread(str(out / "depth_png" / f"{name}.png"), cv2.IMREAD_UNCHANGED)
    np.testing.assert_array_equal(png, image_io.depth_to_png(depth))
    points, colours = export.read_ply(out / "ply" / f"{name}.ply")
    assert points.shape == (48 * 60, 3)
    np.testing.assert_allclose(points[:, 2], depth.ravel(), rtol=1e-5)
    np.testing.assert_array_equal(colours, originals[i].reshape(-1, 3))
    assert cv2.imread(str(out / "reflectance" / f"{name}.png")).shape == (48, 60, 3)
    assert cv2.imread(str(out / "montage" / f"{name}.png")).shape == (48, 4 * 60, 3)
  meta = json.loads((out / "predict.json").read_text())
  assert meta["num_frames"] == 3 and meta["scale"]["mode"] == "none" and meta["depth_png_scale"] == 256.0
  assert meta["resolution"] == [48, 60] and meta["model_resolution"] == [HEIGHT, WIDTH]
  assert meta["outputs"] == ["depth", "reflectance", "illumination", "ply"] and meta["field_of_view"]["coverage"] == 1
  video = cv2.VideoCapture(str(out / "montage.mp4"))
  assert int(video.get(cv2.CAP_PROP_FRAME_WIDTH)) == 4 * 60 and int(video.get(cv2.CAP_PROP_FRAME_COUNT)) == 3


def test_predict_at_the_models_resolution_and_depth_alone(tmp_path, model):
  cfg, variables, predictor = model
  folder = frames_folder(tmp_path / "frames")
  out = tmp_path / "out"
  depth_only = inference.make_predictor(cfg, variables, outputs=("depth",))
  frames = np.stack([image_io.resize(image_io.read_rgb(str(folder / f"{i:06d}.png")), HEIGHT, WIDTH)
                     for i in range(3)])
  assert set(depth_only(frames)) == {"disp", "depth"}
  assert predict_cli.predict(parse(["--input", str(folder), "--out", str(out), "--model-res"]), cfg, depth_only) == 0
  assert sorted(p.name for p in out.iterdir() if p.is_dir()) == ["depth", "depth_color", "depth_png", "montage"]
  expected = predictor(frames)["depth"]
  for i in range(3):
    np.testing.assert_allclose(np.load(out / "depth" / f"{i:06d}.npy"), expected[i, ..., 0], rtol=1e-5)
  assert cv2.imread(str(out / "montage" / "000000.png")).shape == (HEIGHT, 2 * WIDTH, 3)
  assert predict_lib.model_outputs(predict_cli.parse_outputs("ply,depth,illumination")) == ("depth", "illumination")


def test_predict_leaves_what_lies_outside_the_field_of_view_invalid(tmp_path, model, capsys):
  from tests import data_trees
  cfg, _, predictor = model
  scope, disc = data_trees.scope_frames(3, 48, 64, 28)
  folder = tmp_path / "scope"
  for i, frame in enumerate(scope):
    image_io.write_rgb(str(folder / f"{i:06d}.png"), frame)
  out = tmp_path / "out"
  assert predict_cli.predict(parse(["--input", str(folder), "--out", str(out), "--outputs",
                                    "depth,reflectance,illumination", "--batch-size", "2"]), cfg, predictor) == 0
  assert "field of view (estimated from the frames of" in capsys.readouterr().err
  from delightmono_jax.data import fov_mask
  inside = fov_mask.estimate(iter(scope), "frames")
  assert (inside != disc).any() and not (inside & ~disc).any()
  for i in range(3):
    depth = np.load(out / "depth" / f"{i:06d}.npy")
    assert np.isnan(depth[~inside]).all() and np.isfinite(depth[inside]).all() and (depth[inside] > 0).all()
    png = cv2.imread(str(out / "depth_png" / f"{i:06d}.png"), cv2.IMREAD_UNCHANGED)
    assert (png[~inside] == 0).all() and (png[inside] > 0).all()
    for sub in ("depth_color", "reflectance", "illumination"):
      image = cv2.imread(str(out / sub / f"{i:06d}.png"), cv2.IMREAD_UNCHANGED)
      assert (image[~inside] == 0).all() and image[inside].any(), sub
  fov_mask.write(str(folder / "mask.png"), np.ones((48, 64), bool))   # a mask file replaces the estimate
  assert predict_cli.predict(parse(["--input", str(folder), "--out", str(tmp_path / "o2")]), cfg, predictor) == 0
  assert np.isfinite(np.load(tmp_path / "o2" / "depth" / "000000.npy")).all()


def test_predict_video_with_fixed_and_median_gt_scales(tmp_path, model):
  cfg, _, predictor = model
  video_path = tmp_path / "clip.mp4"
  writer = cv2.VideoWriter(str(video_path), cv2.VideoWriter_fourcc(*"mp4v"), 5.0, (WIDTH, HEIGHT))
  rng = np.random.default_rng(1)
  for _ in range(3):
    writer.write(rng.integers(0, 256, (HEIGHT, WIDTH, 3), dtype=np.uint8))
  writer.release()
  fixed = tmp_path / "fixed"
  predict_cli.predict(parse(["--input", str(video_path), "--out", str(fixed), "--scale", "fixed=2.5",
                             "--batch-size", "3"]), cfg, predictor)
  gt_dir = tmp_path / "gt"
  gt_dir.mkdir()
  for i in range(3):
    np.save(gt_dir / f"{i:06d}.npy", np.full((32, 32), 40.0 + i, np.float32))
  median = tmp_path / "median"
  predict_cli.predict(parse(["--input", str(video_path), "--out", str(median), "--scale", "median-gt",
                             "--gt-depth", str(gt_dir), "--batch-size", "3"]), cfg, predictor)
  for i in range(3):
    d_fixed = np.load(fixed / "depth" / f"{i:06d}.npy")
    d_median = np.load(median / "depth" / f"{i:06d}.npy")
    small = cv2.resize(1.0 / d_median, (32, 32))
    assert np.median(1.0 / small) == pytest.approx(40.0 + i, rel=1e-4)
    np.testing.assert_allclose(d_fixed / 2.5 * (d_median[0, 0] / (d_fixed[0, 0] / 2.5)), d_median, rtol=1e-4)
  assert len(json.loads((median / "predict.json").read_text())["scale"]["ratios"]) == 3


def truncated_video(path, frames=12):
  """An MJPG clip whose container announces ``frames`` frames, cut to its first half of bytes."""
  writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 5.0, (WIDTH, HEIGHT))
  rng = np.random.default_rng(2)
  for _ in range(frames):
    writer.write(rng.integers(0, 256, (HEIGHT, WIDTH, 3), dtype=np.uint8))
  writer.release()
  path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])
  return path


def test_a_video_that_stops_decoding_fails_or_with_skip_bad_lists_its_missing_frames(tmp_path, model):
  cfg, _, predictor = model
  video = truncated_video(tmp_path / "cut.avi")
  with pytest.raises(ValueError, match=r"cut.avi': frame \d+ of 12 cannot be read; pass --skip-bad"):
    predict_cli.predict(parse(["--input", str(video), "--out", str(tmp_path / "out"), "--mask", "none"]), cfg,
                        predictor)
  assert not (tmp_path / "out").exists()
  out = tmp_path / "skipped"
  predict_cli.predict(parse(["--input", str(video), "--out", str(out), "--mask", "none", "--skip-bad"]), cfg,
                      predictor)
  meta = json.loads((out / "predict.json").read_text())
  written = sorted(p.stem for p in (out / "depth").iterdir())
  assert 0 < meta["num_frames"] == len(written) < 12
  assert len(meta["skipped_frames"]) == 12 - len(written)
  assert written == [f"{i:06d}" for i in range(len(written))]
  assert f"frame {len(written)} of 12 cannot be read" in meta["skipped_frames"][0]


def test_skip_bad_leaves_out_a_corrupt_or_resized_frame_of_a_folder(tmp_path, model):
  cfg, _, predictor = model
  folder = frames_folder(tmp_path / "frames", n=5)
  (folder / "000001.png").write_bytes(b"garbage")
  image_io.write_rgb(str(folder / "000003.png"), np.zeros((50, 60, 3), np.uint8))
  out = tmp_path / "out"
  predict_cli.predict(parse(["--input", str(folder), "--out", str(out), "--batch-size", "2", "--skip-bad"]), cfg,
                      predictor)
  assert sorted(p.stem for p in (out / "depth").iterdir()) == ["000000", "000002", "000004"]
  skipped = json.loads((out / "predict.json").read_text())["skipped_frames"]
  assert len(skipped) == 2 and "000001.png" in skipped[0] and "000003.png is 60x50" in skipped[1]


def test_a_failed_run_stops_its_reader_thread(tmp_path, model):
  # a reader left inside OpenCV's decoder when the interpreter exits aborts the process (SIGABRT, not exit code 2)
  cfg, _, _ = model
  video = truncated_video(tmp_path / "cut.avi", frames=40)

  def failing(images):
    raise RuntimeError("model failed")

  before = set(threading.enumerate())
  with pytest.raises(RuntimeError, match="model failed"):
    predict_cli.predict(parse(["--input", str(video), "--out", str(tmp_path / "out"), "--batch-size", "1",
                               "--mask", "none", "--skip-bad"]), cfg, failing)
  assert set(threading.enumerate()) <= before


def test_median_gt_scaling_checks_every_frames_ground_truth_before_any_model_runs(tmp_path):
  folder = frames_folder(tmp_path / "frames", n=3)
  gt = tmp_path / "gt"
  with pytest.raises(FileNotFoundError, match="gt_depth .*gt' is not a folder"):
    predict_lib.plan(str(folder), scale="median-gt", gt_depth=str(gt))
  gt.mkdir()
  np.save(gt / "000000.npy", np.ones((4, 4), np.float32))
  cv2.imwrite(str(gt / "000002.png"), np.ones((4, 4), np.uint16))
  with pytest.raises(FileNotFoundError, match=r"no 000001.npy or 000001.png, the ground truth of frame 000001 \(1 "
                                              r"of the input's 3 frames have none\)"):
    predict_lib.plan(str(folder), scale="median-gt", gt_depth=str(gt))
  np.save(gt / "000001.npy", np.ones((4, 4), np.float32))
  assert predict_lib.plan(str(folder), scale="median-gt", gt_depth=str(gt)).scale_mode == "median-gt"


def test_mixed_sizes_fail_and_leave_nothing(tmp_path, model):
  cfg, _, predictor = model
  folder = frames_folder(tmp_path / "frames", n=4)
  image_io.write_rgb(str(folder / "000003.png"), np.zeros((50, 60, 3), np.uint8))
  out = tmp_path / "out"
  with pytest.raises(ValueError, match="000003.png is 60x50 but 000000.png is 60x48"):
    predict_cli.predict(parse(["--input", str(folder), "--out", str(out), "--batch-size", "2"]), cfg, predictor)
  assert sorted(p.name for p in tmp_path.iterdir()) == ["frames"]


def test_the_progress_line_counts_frames_per_second_and_the_eta_from_the_first_batch(monkeypatch):
  import io
  clock = iter([100.0, 104.0, 106.0])       # the first batch ends at 100 s (it compiles), then 2 s per batch
  monkeypatch.setattr(progress_lib.time, "perf_counter", lambda: next(clock))
  stream = io.StringIO()
  progress = progress_lib.Progress("predict", 20, stream=stream)
  progress.advance(4)
  assert stream.getvalue().endswith("predict [####                ] 4/20 frames | - frames/s | ETA --:--:--")
  progress.advance(4)
  assert stream.getvalue().endswith("8/20 frames | 1.00 frames/s | ETA 00:00:12")
  progress.advance(4, note="seq_1")
  assert stream.getvalue().endswith("12/20 frames | 1.33 frames/s | ETA 00:00:06 | seq_1   ")
  progress.message("done")
  assert stream.getvalue().endswith("seq_1   \ndone\n")


def test_bad_inputs_give_clear_errors(tmp_path, model):
  cfg, _, predictor = model
  bad_video = tmp_path / "broken.mp4"
  bad_video.write_bytes(b"not a video at all")
  with pytest.raises(ValueError, match="cannot be opened"):
    predict_cli.predict(parse(["--input", str(bad_video), "--out", str(tmp_path / "o1")]), cfg, predictor)
  folder = frames_folder(tmp_path / "noK", intrinsics=False)
  with pytest.raises(FileNotFoundError, match="--outputs ply needs camera intrinsics"):
    predict_cli.predict(parse(["--input", str(folder), "--out", str(tmp_path / "o2"), "--outputs", "depth,ply"]), cfg,
                        predictor)
  for outputs, message in (("depth,mesh", "expected a comma-separated list of depth, reflectance"),
                           ("ply", "ply is made from the depth"), ("", "expected a comma-separated list")):
    with pytest.raises(ValueError, match=message):
      predict_cli.predict(parse(["--input", str(folder), "--out", str(tmp_path / "o2"), "--outputs", outputs]), cfg,
                          predictor)
  for scale, message in (("fixed=-1", "fixed=F"), ("median-gt", "--gt-depth"), ("big", "expected none")):
    with pytest.raises(ValueError, match=message):
      predict_cli.predict(parse(["--input", str(folder), "--out", str(tmp_path / "o3"), "--scale", scale]), cfg,
                          predictor)
  (tmp_path / "gt").mkdir()
  np.save(tmp_path / "gt" / "000000.npy", np.ones((48, 60), np.float32))
  with pytest.raises(FileNotFoundError, match=r"gt_depth '.*gt': no 000001.npy or 000001.png"):
    predict_cli.predict(parse(["--input", str(folder), "--out", str(tmp_path / "o4"), "--scale", "median-gt",
                               "--gt-depth", str(tmp_path / "gt")]), cfg, predictor)
  assert not (tmp_path / "o4").exists()
  (tmp_path / "full").mkdir()
  (tmp_path / "full" / "x").write_text("x")
  with pytest.raises(ValueError, match="not an empty folder"):
    predict_cli.predict(parse(["--input", str(folder), "--out", str(tmp_path / "full")]), cfg, predictor)
  assert not [p for p in tmp_path.iterdir() if p.name.startswith("o")]


def test_variables_of_another_config_are_refused(model):
  cfg, variables, _ = model
  other = dataclasses.replace(cfg, model=dataclasses.replace(cfg.model, depth_layers=34))
  with pytest.raises(ValueError, match="another model config"):
    inference.make_predictor(other, variables, source="checkpoint ckpt")
  incomplete = {k: v for k, v in variables.items() if k != "illumination"}
  with pytest.raises(ValueError, match="group 'illumination' missing"):
    inference.make_predictor(cfg, incomplete)


def synthetic_dataset(root, frames=3):
  """A tiny dataset in the synthetic layout (docs/data_and_evaluation.md), written by hand."""
  rng = np.random.default_rng(2)
  seq = root / "seq_000"
  for sub in ("rgb", "depth", "maps"):
    (seq / sub).mkdir(parents=True)
  image_io.write_intrinsics_json(str(seq / "intrinsics.json"), np.array([[0.8, 0, 0.5], [0, 1.0, 0.5], [0, 0, 1]]),
                                 48, 60, model="pinhole")
  for i in range(frames):
    image_io.write_rgb(str(seq / "rgb" / f"{i:06d}.png"), rng.integers(0, 256, (48, 60, 3), dtype=np.uint8))
    depth = rng.uniform(30, 150, (48, 60)).astype(np.float32)
    depth[:4] = 0.0
    np.save(seq / "depth" / f"{i:06d}.npy", depth)
    np.savez(seq / "maps" / f"{i:06d}.npz", valid=depth > 0, albedo=rng.random((48, 60, 3)).astype(np.float16),
             illumination=rng.random((48, 60)).astype(np.float16))
  np.save(seq / "poses.npy", np.tile(np.eye(4), (frames, 1, 1)))
  (root / "splits").mkdir()
  (root / "splits" / "test_files.txt").write_text("".join(f"seq_000\t{i}\tl\n" for i in range(frames)))
  return root


def test_evaluate_matches_depth_eval_and_writes_reports(tmp_path, model, capsys):
  from delightmono_jax.eval import depth_eval, evaluate_cli, protocols
  cfg, _, predictor = model
  root = synthetic_dataset(tmp_path / "synth")
  parser = argparse.ArgumentParser()
  evaluate_cli.add_arguments(parser)
  args = parser.parse_args(["--checkpoint", "injected", "--data", str(root), "--dataset", "synthetic",
                            "--batch-size", "3", "--out", str(tmp_path / "report")])
  report = evaluate_cli.evaluate(args, cfg, predictor)
  images = np.stack([image_io.resize(image_io.read_rgb(str(root / "seq_000" / "rgb" / f"{i:06d}.png")), HEIGHT,
                                     WIDTH) for i in range(3)])
  disps = predictor(images)["disp"]
  gts = [np.load(root / "seq_000" / "depth" / f"{i:06d}.npy") for i in range(3)]
  expected = depth_eval.evaluate_depth(gts, list(disps), protocols.get_protocol("synthetic"))
  for name, value in expected.metrics.items():
    assert report["depth"]["metrics"][name] == pytest.approx(value, rel=1e-5)
  assert report["depth"]["protocol"]["name"] == "synthetic" and report["depth"]["num_frames"] == 3
  assert len(report["illumination_strata"]["bins"]) == 4 and report["decomposition"]["num_frames"] == 3
  # the flat-wall reference: each frame's median gt depth everywhere, by an independent numpy computation
  wall = np.mean([np.mean(np.abs(g[g > 0] - np.median(g[g > 0])) / g[g > 0]) for g in gts])
  assert report["flat_wall"]["metrics"]["abs_rel"] == pytest.approx(wall, rel=1e-5)
  printed = capsys.readouterr().out
  assert "protocol synthetic" in printed and "abs_rel" in printed and "3 evaluated, 0 dropped" in printed
  assert f"a flat wall at the median depth: abs_rel {wall:.4f}" in printed
  saved = json.loads((tmp_path / "report.json").read_text())
  assert saved["depth"]["metrics"] == report["depth"]["metrics"]
  lines = (tmp_path / "report.csv").read_text().splitlines()
  assert lines[0] == "row,abs_rel,sq_rel,rmse,rmse_log,a1,a2,a3,num_frames,protocol"
  assert [line.split(",")[0] for line in lines[1:]] == ["mean", "ci95_lo", "ci95_hi", "illumination_q1",
                                                        "illumination_q2", "illumination_q3", "illumination_q4"]


def test_evaluate_scores_a_frame_folder_inside_its_field_of_view(tmp_path, model):
  """A user's folder with sparse depth for two frames: median scaling, the pixels outside the field of view left
  out even where the depth file has values there."""
  from delightmono_jax.data import fov_mask
  from delightmono_jax.eval import depth_eval, evaluate_cli, protocols
  from tests import data_trees
  cfg, _, predictor = model
  scope, disc = data_trees.scope_frames(4, 48, 64, 28)
  root = tmp_path / "frames"
  for n in range(4):
    image_io.write_rgb(str(root / f"{n:06d}.png"), scope[n])
  data_trees.write_intrinsics(str(root / "intrinsics.json"), 64, 48)
  rng = np.random.default_rng(4)
  (root / "depth").mkdir()
  gts = {}
  for n in (1, 2):
    gt = np.where(rng.uniform(size=(48, 64)) < 0.3, rng.uniform(20, 120, (48, 64)), 0.0).astype(np.float32)
    np.save(root / "depth" / f"{n:06d}.npy", gt)
    gts[n] = gt
  parser = argparse.ArgumentParser()
  evaluate_cli.add_arguments(parser)
  args = parser.parse_args(["--checkpoint", "injected", "--data", str(root), "--dataset", "folder", "--batch-size",
                            "2"])
  report = evaluate_cli.evaluate(args, cfg, predictor)
  fov = fov_mask.estimate(iter(scope), "frames")
  assert (gts[1][~fov] > 0).any()                     # the depth files do have values outside the view
  images = np.stack([image_io.resize(scope[n], HEIGHT, WIDTH) for n in (1, 2)])
  expected = depth_eval.evaluate_depth([np.where(fov, gts[n], 0.0) for n in (1, 2)], list(predictor(images)["disp"]),
                                       protocols.get_protocol("scared_af"))
  assert report["depth"]["num_frames"] == 2 and report["depth"]["protocol"]["name"] == "scared_af"
  for name, value in expected.metrics.items():
    assert report["depth"]["metrics"][name] == pytest.approx(value, rel=1e-5)
