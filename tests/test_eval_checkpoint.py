"""`evaluate`, `predict`, the Python API and `export` on a real checkpoint: trained once by `train.loop.train` with
the real networks (64x64, batch 2, 2 steps, a checkpoint per step), restored by `restore_for_inference`, run through
`cli.main`."""
import dataclasses
import json
import pathlib
import shutil
import subprocess
import sys
import warnings

import cv2
import delightmono_jax
import jax
import numpy as np
import pytest

from delightmono_jax import cli, models
from delightmono_jax import config as config_lib
from delightmono_jax.data import image_io
from delightmono_jax.eval import pose_eval
from delightmono_jax.ops import geometry
from delightmono_jax.ops.metrics import disp_to_depth
from delightmono_jax.train import loop
from delightmono_jax.train.checkpoint import CheckpointMismatchError, Checkpoints, restore_for_inference
from delightmono_jax.weights.cli import import_weights
from tests import data_trees
from tests.test_eval_trajectories import curved_trajectory
from tests.test_weights import (_assert_close, _to_torch_images, _torch_depth_decoder, _torch_pose_decoder,
                                _torch_resnet, needs_torch, torch)

pytestmark = pytest.mark.slow
ROOT = pathlib.Path(__file__).resolve().parent.parent
SIZE = 64
FRAMES = 8


def small_config():
  cfg = config_lib.Config(name="eval_integration")
  return dataclasses.replace(
      cfg, data=dataclasses.replace(cfg.data, height=SIZE, width=SIZE, augment=False),
      # the second depth pass and reflectance of every frame add nothing to a checkpoint test but compile time
      loss=dataclasses.replace(cfg.loss, use_degradation=False, use_pe_reflectance=False),
      train=dataclasses.replace(cfg.train, batch_size=2, max_steps=2, log_every=1, image_every=0,
                                checkpoint_every=1, validate=False))


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
  root = tmp_path_factory.mktemp("data")
  data_trees.make_synthetic(str(root), sequences=2, frames=FRAMES, height=SIZE, width=SIZE)
  np.save(root / "seq_001" / "poses.npy", curved_trajectory(FRAMES, 1))
  workdir = tmp_path_factory.mktemp("run")
  result = loop.train(small_config(), workdir, str(root))
  return root, workdir, result


@pytest.fixture(scope="module")
def direct(trained):
  """The model's outputs computed here from restore_for_inference's variables (not through eval.inference)."""
  _, workdir, _ = trained
  cfg, variables = restore_for_inference(workdir)
  networks = models.build_networks(cfg.model)

  @jax.jit
  def depth(images):
    sigmoid = networks.depth.apply(variables["depth"], images.astype(np.float32) / 255.0, train=False)[0]
    return disp_to_depth(sigmoid, cfg.model.min_depth, cfg.model.max_depth)[1]

  @jax.jit
  def pose(pairs):
    axisangle, translation = networks.pose.apply(variables["pose"], pairs.astype(np.float32) / 255.0, train=False)
    return geometry.transformation_from_parameters(axisangle, translation)   # maps camera k into camera k + 1

  return lambda x: np.asarray(depth(x)), lambda x: np.asarray(pose(x))


def _rgb(root, n):
  return image_io.read_rgb(str(root / "seq_001" / "rgb" / f"{n:06d}.png"))


def test_restore_returns_the_trained_variables_on_the_default_device_without_warnings(trained):
  root, workdir, result = trained
  with warnings.catch_warnings(record=True) as caught:
    warnings.simplefilter("always")
    cfg, variables = restore_for_inference(workdir)
  assert not [w for w in caught if "Sharding info" in str(w.message)]
  resolved = config_lib.resolve(small_config())   # what ran: the defaults filled, the data path recorded
  assert cfg == dataclasses.replace(resolved, data=dataclasses.replace(resolved.data, path=str(root)))
  assert sorted(variables) == sorted(models.GROUPS)
  trained_vars = jax.device_get({g: {"params": result.state.params[g],
                                     **({"batch_stats": result.state.batch_stats[g]}
                                        if g in result.state.batch_stats else {})} for g in result.state.params})
  for (path, a), (_, b) in zip(jax.tree_util.tree_leaves_with_path(variables),
                               jax.tree_util.tree_leaves_with_path(trained_vars), strict=True):
    assert a.sharding == jax.sharding.SingleDeviceSharding(jax.devices()[0]), path
    np.testing.assert_array_equal(np.asarray(a), b, err_msg=jax.tree_util.keystr(path))


def test_evaluate_on_the_workdir_scores_depth_and_pose_and_writes_reports(trained, direct, tmp_path, capsys):
  root, workdir, _ = trained
  prefix = tmp_path / "report"
  assert cli.main(["evaluate", "--checkpoint", str(workdir), "--data", str(root), "--split", "test", "--out",
                   str(prefix), "--batch-size", "2"]) == 0
  printed = capsys.readouterr().out
  assert "protocol synthetic" in printed and "snippet ATE" in printed
  report = json.loads((tmp_path / "report.json").read_text())
  assert report["depth"]["num_frames"] == FRAMES - 2 and report["config"] == "eval_integration"
  assert (tmp_path / "report.csv").read_text().splitlines()[1].startswith("mean,")
  # the depth metrics are those of the model's own depth maps
  from delightmono_jax.eval import depth_eval, protocols
  frames = range(1, FRAMES - 1)
  depths = direct[0](np.stack([_rgb(root, n) for n in frames]))
  gts = [np.load(root / "seq_001" / "depth" / f"{n:06d}.npy") for n in frames]
  expected = depth_eval.evaluate_depth(gts, list(1.0 / depths), protocols.get_protocol("synthetic"))
  for name, value in expected.metrics.items():
    assert report["depth"]["metrics"][name] == pytest.approx(value, rel=1e-3, abs=1e-6), name
  # pose: one run of FRAMES - 2 pairs; the exported trajectory is the pose net's chained output
  pose = report["pose"]
  assert pose["num_pairs"] == FRAMES - 2 and len(pose["trajectories"]) == 1
  assert np.isfinite(pose["snippet"]["ate_mean"]) and pose["trajectories"][0]["num_poses"] == FRAMES - 1
  pairs = np.stack([np.concatenate([_rgb(root, n), _rgb(root, n + 1)], -1) for n in frames])
  gt_poses = curved_trajectory(FRAMES, 1)
  chained = gt_poses[1] @ pose_eval.accumulate(np.linalg.inv(direct[1](pairs)))
  table = np.loadtxt(tmp_path / "report_trajectories" / "seq_001_000001_pred.tum")
  np.testing.assert_array_equal(table[:, 0], np.arange(1, FRAMES))
  np.testing.assert_allclose(table[:, 1:4], chained[:, :3, 3], rtol=1e-4, atol=1e-4)
  assert (tmp_path / "report_trajectories" / "seq_001_000001_gt.tum").is_file()


def test_predict_writes_every_file_and_the_models_depth(trained, direct, tmp_path):
  _, workdir, _ = trained
  folder = tmp_path / "frames"
  folder.mkdir()
  rng = np.random.default_rng(0)
  frames = rng.integers(0, 256, (3, SIZE, SIZE, 3), dtype=np.uint8)
  for i, frame in enumerate(frames):
    image_io.write_rgb(str(folder / f"f{i}.png"), frame)
  image_io.write_intrinsics_json(str(folder / "intrinsics.json"),
                                 np.array([[0.8, 0, 0.5], [0, 1.0, 0.5], [0, 0, 1]]), SIZE, SIZE)
  out = tmp_path / "out"
  assert cli.main(["predict", "--checkpoint", str(workdir), "--input", str(folder), "--out", str(out),
                   "--outputs", "depth,reflectance,illumination,ply", "--batch-size", "2"]) == 0
  expected = direct[0](frames)
  for i in range(3):
    for sub, ext in (("depth_png", "png"), ("depth_color", "png"), ("reflectance", "png"), ("illumination", "png"),
                     ("ply", "ply")):
      assert (out / sub / f"f{i}.{ext}").is_file(), (sub, i)
    depth = np.load(out / "depth" / f"f{i}.npy")
    np.testing.assert_allclose(depth, expected[i, ..., 0], rtol=1e-4)
  assert (out / "COMPLETE").is_file() and json.loads((out / "predict.json").read_text())["num_frames"] == 3


def test_a_checkpoint_step_directory_works_and_is_that_step(trained, tmp_path):
  root, workdir, _ = trained
  step_one = workdir / "checkpoints" / "1"
  _, first = restore_for_inference(step_one)
  _, latest = restore_for_inference(workdir)
  _, second = restore_for_inference(workdir / "checkpoints" / "2")
  for a, b in zip(jax.tree.leaves(latest), jax.tree.leaves(second), strict=True):
    np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
  assert any(not np.array_equal(a, b) for a, b in zip(jax.tree.leaves(first), jax.tree.leaves(latest)))
  assert cli.main(["evaluate", "--checkpoint", str(step_one), "--data", str(root), "--no-pose", "--out",
                   str(tmp_path / "one"), "--batch-size", "2"]) == 0
  report = json.loads((tmp_path / "one.json").read_text())
  assert report["checkpoint"] == str(step_one) and "pose" not in report


def test_a_workdir_of_another_model_config_is_refused_clearly(trained, tmp_path):
  root, workdir, result = trained
  other = dataclasses.replace(small_config(), model=dataclasses.replace(small_config().model,
                                                                         reflectance_channels=32))
  edited = tmp_path / "edited"
  shutil.copytree(workdir, edited)
  (edited / "config.json").write_text(json.dumps(config_lib.to_dict(other)))
  with pytest.raises(CheckpointMismatchError, match=r"config.json describes another model .*reflectance_channels"):
    cli.main(["--debug", "evaluate", "--checkpoint", str(edited), "--data", str(root), "--out", str(tmp_path / "r1")])
  # a checkpoint whose arrays do not fit the model its config describes
  mismatched = Checkpoints(tmp_path / "mismatched")
  mismatched.save(result.state, other, 0)
  mismatched.wait()
  mismatched.close()
  with pytest.raises(ValueError, match=r"reflectance.* has shape .*another model config"):
    cli.main(["--debug", "evaluate", "--checkpoint", str(tmp_path / "mismatched"), "--data", str(root), "--out",
              str(tmp_path / "r2")])
  assert not list(tmp_path.glob("r[12]*"))


# ---------------------------------------------------------------------------------- the Python API and export

def test_load_model_predicts_the_models_maps_at_the_frames_size(trained, direct):
  _, workdir, _ = trained
  model = delightmono_jax.load_model(workdir)
  assert model.resolution == (SIZE, SIZE) and model.config.name == "eval_integration"
  frames = np.random.default_rng(1).integers(0, 256, (3, SIZE, SIZE, 3), dtype=np.uint8)
  expected = direct[0](frames)[..., 0]
  maps = model.predict(frames, batch_size=2)   # 2 + a padded batch of 1
  np.testing.assert_allclose(maps["depth"], expected, rtol=1e-4)
  np.testing.assert_allclose(maps["disp"], 1.0 / expected, rtol=1e-4)
  np.testing.assert_allclose(model.predict(frames[1])["depth"], expected[1], rtol=1e-4)   # one frame, no batch axis
  np.testing.assert_allclose(model.predict(frames / 255.0)["depth"], expected, rtol=1e-4)   # float in [0, 1]
  # another size: area-shrunk in, disparity upsampled bilinearly out, then inverted
  large = np.repeat(np.repeat(frames, 2, 1), 3, 2)
  shrunk = np.stack([cv2.resize(f, (SIZE, SIZE), interpolation=cv2.INTER_AREA) for f in large])
  disp = [cv2.resize(1.0 / d, (3 * SIZE, 2 * SIZE), interpolation=cv2.INTER_LINEAR) for d in direct[0](shrunk)[..., 0]]
  got = model.predict(large, outputs=("depth", "reflectance", "illumination"))
  assert got["depth"].shape == (3, 2 * SIZE, 3 * SIZE) and got["depth"].dtype == np.float32
  np.testing.assert_allclose(got["depth"], 1.0 / np.stack(disp), rtol=1e-4)
  assert got["reflectance"].shape == (3, 2 * SIZE, 3 * SIZE, 3) and got["illumination"].shape == (3, 2 * SIZE, 3 * SIZE)
  assert model.predict(large, model_res=True)["depth"].shape == (3, SIZE, SIZE)
  for bad, match in ((frames[..., :2], r"expected one RGB frame \[H, W, 3\]"), (frames * 1.0, "in \\[0, 1\\]"),
                     (frames.astype(np.int32), "dtype int32")):
    with pytest.raises(ValueError, match=match):
      model.predict(bad)
  with pytest.raises(ValueError, match="expected some of"):
    model.predict(frames, outputs=("normals",))


def test_exported_model_runs_with_jax_and_numpy_alone_and_equals_predict(trained, tmp_path):
  _, workdir, _ = trained
  out = tmp_path / "exported"
  assert cli.main(["export", "--checkpoint", str(workdir), "--out", str(out)]) == 0
  metadata = json.loads((out / "metadata.json").read_text())
  assert (metadata["height"], metadata["width"]) == (SIZE, SIZE) and metadata["platforms"] == ["cpu", "cuda", "tpu"]
  frames = np.random.default_rng(2).integers(0, 256, (5, SIZE, SIZE, 3), dtype=np.uint8)
  np.save(tmp_path / "frames.npy", frames)
  # the package, Flax, orbax and OpenCV made unimportable: run.py needs jax and numpy only
  blocked = "delightmono_jax flax orbax optax cv2 grain".split()
  script = (f"import runpy, sys\nfor name in {blocked!r}: sys.modules[name] = None\n"
            f"sys.argv = ['run.py', 'frames.npy', 'depth.npy', '--batch-size', '2']\n"
            f"runpy.run_path({str(out / 'run.py')!r}, run_name='__main__')\n")
  done = subprocess.run([sys.executable, "-c", script], cwd=tmp_path, capture_output=True, text=True, timeout=300)
  assert done.returncode == 0, done.stderr
  depth = np.load(tmp_path / "depth.npy")
  assert depth.shape == (5, SIZE, SIZE) and depth.dtype == np.float32
  expected = delightmono_jax.load_model(workdir).predict(frames, model_res=True)["depth"]
  np.testing.assert_allclose(depth, expected, rtol=1e-5)
  np.save(tmp_path / "small.npy", frames[:, :32])
  done = subprocess.run([sys.executable, str(out / "run.py"), "small.npy", "x.npy"], cwd=tmp_path,
                        capture_output=True, text=True, timeout=300)
  assert done.returncode == 2 and f"expected uint8 [N, {SIZE}, {SIZE}, 3]" in done.stderr
  np.savez(tmp_path / "frames.npz", frames=frames)
  for name, message in (("missing.npy", "No such file"), ("frames.npz", "an archive of arrays, expected one uint8")):
    done = subprocess.run([sys.executable, str(out / "run.py"), name, "x.npy"], cwd=tmp_path, capture_output=True,
                          text=True, timeout=300)
    assert done.returncode == 2 and "run.py: error: " in done.stderr and message in done.stderr, done.stderr
  with pytest.raises(ValueError, match="--out .* already exists"):
    cli.main(["--debug", "export", "--checkpoint", str(workdir), "--out", str(out)])
  with pytest.raises(ValueError, match="expected some of"):
    cli.main(["--debug", "export", "--checkpoint", str(workdir), "--out", str(tmp_path / "x"), "--platforms", "gpu"])


@needs_torch
def test_monodepth2_export_loads_strictly_into_the_torch_networks_and_reads_back(trained, tmp_path):
  _, workdir, _ = trained
  out = tmp_path / "md2"
  assert cli.main(["export", "--checkpoint", str(workdir), "--out", str(out), "--format", "monodepth2"]) == 0
  files = {stem: torch.load(out / f"{stem}.pth", weights_only=True) for stem in ("encoder", "depth", "pose_encoder",
                                                                                  "pose")}
  assert (files["encoder"]["height"], files["encoder"]["width"], files["encoder"]["use_stereo"]) == (SIZE, SIZE, False)
  strip = lambda sd: {k[len("encoder."):]: v for k, v in sd.items() if k.startswith("encoder.")}
  encoder, decoder = _torch_resnet(18), _torch_depth_decoder(models.encoder_channels(18))
  encoder.load_state_dict(strip(files["encoder"]))   # strict: every key present, none left over
  decoder.load_state_dict(files["depth"])
  pose_encoder, pose_decoder = _torch_resnet(18, num_input_images=2), _torch_pose_decoder(models.encoder_channels(18))
  pose_encoder.load_state_dict(strip(files["pose_encoder"]))
  pose_decoder.load_state_dict(files["pose"])
  _, variables = restore_for_inference(workdir)
  images = np.random.default_rng(3).uniform(size=(2, SIZE, SIZE, 3)).astype(np.float32)
  with torch.no_grad():
    reference = decoder.eval()(encoder.eval()(_to_torch_images(images)))
    pairs = np.concatenate([images, images[::-1]], -1)
    axisangle, translation = pose_decoder.eval()(pose_encoder.eval()(_to_torch_images(pairs))[-1])
  ours = models.DepthNet(18).apply(variables["depth"], images, train=False)
  for scale in reference:
    _assert_close(ours[scale], reference[scale])
  ours_pose = models.PoseNet(18).apply(variables["pose"], pairs, train=False)
  _assert_close(ours_pose[0], axisangle[:, 0, 0])
  _assert_close(ours_pose[1], translation[:, 0, 0])
  imported = import_weights(monodepth2_dir=str(out))   # and back through import-weights
  for group in ("depth", "pose"):
    for (path, a), (_, b) in zip(jax.tree_util.tree_leaves_with_path(imported[group]),
                                 jax.tree_util.tree_leaves_with_path(jax.device_get(variables[group])), strict=True):
      np.testing.assert_array_equal(a, b, err_msg=jax.tree_util.keystr(path))


def test_the_readme_python_example_runs_as_written(trained, monkeypatch, capsys):
  _, workdir, _ = trained
  readme = (ROOT / "README.md").read_text()
  example = readme.split("```python\n", 1)[1].split("```", 1)[0]
  assert 'load_model("runs/quickstart")' in example
  exec(compile(example.replace('"runs/quickstart"', repr(str(workdir))), "README.md", "exec"), {})
  assert capsys.readouterr().out.split() == ["(2,", "480,", "640)", "(2,", "480,", "640,", "3)", "(2,", "480,", "640)",
                                             "eval_integration"]
