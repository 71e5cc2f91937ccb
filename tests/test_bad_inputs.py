"""Every bad input and fault a user can meet ends with exit code 2, one line `delightmono COMMAND: error: ...` that
names the problem, and nothing already written changed; defaults follow the dataset; faults lose no checkpoint.

The CLI runs in-process (``cli.main``) with the tiny stand-in networks (``models.build_networks`` patched), so that
a train, evaluate or predict takes seconds."""
import dataclasses
import errno
import hashlib
import importlib
import json
import os
import pathlib
import re
import shutil
import signal
import subprocess
import sys
import types

import cv2
import numpy as np
import pytest

from delightmono_jax import cli, config, models
from delightmono_jax.errors import UserError
from delightmono_jax.train import logger as logger_lib
from delightmono_jax.train import run_dir
from tests import data_trees
from tests.tiny_networks import TinyReflectance, build_tiny_networks

SIZE = 32
CONFIG = '''
import dataclasses
from delightmono_jax import config


def get_config():
  cfg = config.Config(name="bad_inputs")
  return dataclasses.replace(
      cfg, data=dataclasses.replace(cfg.data, height=32, width=32, augment=False),
      train=dataclasses.replace(cfg.train, batch_size=2, max_steps=2, log_every=1, image_every=0,
                                checkpoint_every=1, val_max_batches=1, evaluate_test=False))
'''


class _NaNReflectance(TinyReflectance):
  def __call__(self, images, train=False):
    return super().__call__(images, train) * np.nan


@pytest.fixture(scope="module", autouse=True)
def tiny_models():
  for module, _ in cli.COMMANDS.values():   # imported first, so that a name they import stays the real one
    importlib.import_module(module)
  with pytest.MonkeyPatch.context() as patch:
    patch.setattr(models, "build_networks", build_tiny_networks)
    yield


@pytest.fixture(scope="module")
def root(tmp_path_factory):
  return tmp_path_factory.mktemp("bad_inputs")


@pytest.fixture(scope="module")
def config_file(root):
  path = root / "bad_inputs_config.py"
  path.write_text(CONFIG)
  return str(path)


@pytest.fixture(scope="module")
def synthetic(root):
  return str(data_trees.make_synthetic(str(root / "synthetic"), sequences=2, frames=8, height=SIZE, width=SIZE))


@pytest.fixture(scope="module")
def trained(root, config_file, synthetic):
  """A workdir trained for 2 steps (checkpoints 1 and 2); tests that damage it work on a copy."""
  workdir = root / "trained"
  assert main(["train", "--config", config_file, "--data", synthetic, "--workdir", str(workdir)]) == 0
  return workdir


def main(argv) -> int:
  return cli.main([str(a) for a in argv])


def digest(path) -> dict:
  """relative path -> sha256 of every file under ``path`` (or of ``path`` itself)."""
  path = pathlib.Path(path)
  files = [path] if path.is_file() else sorted(p for p in path.rglob("*") if p.is_file())
  return {str(p.relative_to(path)) if p != path else p.name: hashlib.sha256(p.read_bytes()).hexdigest()
          for p in files}


def refused(capsys, argv, pattern, unchanged=()) -> str:
  """Runs ``delightmono ARGV``; asserts exit 2, a last line ``delightmono CMD: error: ...`` matching ``pattern``,
  no traceback, and every path of ``unchanged`` byte for byte as before. -> the error line."""
  before = {str(p): digest(p) if pathlib.Path(p).exists() else None for p in unchanged}
  capsys.readouterr()
  code = main(argv)
  err = capsys.readouterr().err
  assert code == 2, err
  line = err.strip().splitlines()[-1]
  assert line.startswith(f"delightmono {argv[0]}: error: "), err
  assert "Traceback" not in err
  assert re.search(pattern, line), line
  for p, d in before.items():
    assert (digest(p) if pathlib.Path(p).exists() else None) == d, f"{p} changed"
  return line


def train_argv(config_file, data, workdir, *extra):
  return ["train", "--config", config_file, "--data", data, "--workdir", workdir, *extra]


def copy_run(trained, tmp_path) -> pathlib.Path:
  target = tmp_path / "run"
  shutil.copytree(trained, target)
  return target


def largest_file(step_dir: pathlib.Path) -> pathlib.Path:
  return max((p for p in (step_dir / "state").rglob("*") if p.is_file()), key=lambda p: p.stat().st_size)


# --- config: every mistake fails before anything runs -------------------------------------------------------
@pytest.mark.parametrize("override, pattern", [
    ("train.batch_size=0", r"train\.batch_size=0 \(expected >= 1\)"),
    ("train.keep_checkpoints=0", r"train\.keep_checkpoints=0 \(expected >= 1\)"),
    ("loss.beta=-1", r"loss\.beta=-1\.0 \(expected >= 0"),
    ("data.protocol=nonsense", r"data\.protocol='nonsense' \(expected one of '', 'scared_af'"),
    ("data.height=100", r"data\.height=100 \(expected a positive multiple of 32"),
    ("data.dataset=kitti", r"data\.dataset='kitti' \(expected one of 'synthetic', 'scared'"),
    ("model.dtype=float16", r"model\.dtype='float16' \(expected one of 'float32', 'bfloat16'\)"),
    ("model.scales=(1,2)", r"model\.scales=\(1, 2\) \(expected ascending distinct scales in 0\.\.4, starting at 0"),
    ("model.scales=(0,2,1)", r"model\.scales=\(0, 2, 1\) \(expected ascending"),   # "finest" would be scale 2
    ("optim.learning_rate=0", r"optim\.learning_rate=0\.0 \(expected > 0\)"),
    ("data.frame_offsets=(0,)", r"data\.frame_offsets=\(0,\) \(expected distinct offsets"),
    ("data.frame_offsets=(-1,0,1)", r"data\.frame_offsets=\(-1, 0, 1\) \(expected distinct offsets, 0 \(the target\) "
     "first"),   # frame -1 would be the target, scored against frame 0's ground truth
    ("loss.betta=1", r"LossConfig has no field 'betta'"),
    ("train.epochs=many", r"train\.epochs: expected int, got 'many'"),
])
def test_a_bad_config_value_fails_before_anything_runs(capsys, tmp_path, config_file, synthetic, override, pattern):
  workdir = tmp_path / "w"
  refused(capsys, train_argv(config_file, synthetic, workdir, override), pattern)
  assert not workdir.exists()


def test_an_sci_enhancement_without_its_weights_file_fails_before_any_data_is_read(capsys, tmp_path, config_file,
                                                                                 synthetic, monkeypatch):
  from delightmono_jax.train import data_setup
  monkeypatch.setattr(data_setup, "resolve_data_path", lambda cfg: pytest.fail("the data was read"))
  workdir = tmp_path / "w"
  refused(capsys, train_argv(config_file, synthetic, workdir, "data.enhance=sci"),
          r"data\.enhance='sci' needs data\.sci_weights")
  monkeypatch.chdir(tmp_path)   # a relative path is named as the absolute one recorded in config.json
  refused(capsys, train_argv(config_file, synthetic, workdir, "data.enhance=sci", "data.sci_weights=sci.npz"),
          rf"enhancer file '{re.escape(str(tmp_path / 'sci.npz'))}' does not exist")


def test_every_problem_of_a_config_is_named_at_once():
  cfg = config.Config()
  bad = dataclasses.replace(cfg, train=dataclasses.replace(cfg.train, batch_size=0, log_every=0),
                            loss=dataclasses.replace(cfg.loss, ratio_lo=96.0))
  with pytest.raises(UserError) as caught:
    config.resolve(bad)
  assert "train.batch_size=0" in str(caught.value) and "train.log_every=0" in str(caught.value)
  with pytest.raises(UserError, match=r"loss\.ratio_lo=96\.0 \(expected < loss\.ratio_hi=95\.0\)"):
    config.resolve(dataclasses.replace(cfg, loss=dataclasses.replace(cfg.loss, ratio_lo=96.0)))
  with pytest.raises(UserError, match=r"model\.max_depth=0\.05 \(expected 0 or > model\.min_depth=0\.1\)"):
    config.resolve(dataclasses.replace(cfg, model=dataclasses.replace(cfg.model, max_depth=0.05)))
  with pytest.raises(UserError, match=r"model\.scales=\(0, 4\) \(expected scales in 0\.\.3 for "
                     r"model\.depth_backbone='vit'"):
    config.resolve(dataclasses.replace(cfg, model=dataclasses.replace(cfg.model, depth_backbone="vit", scales=(0, 4))))


@pytest.mark.parametrize("text, pattern", [
    ("from delightmono_jax import config\n"
     "def get_config():\n  return config.Config(data=config.DataConfig(heigth=3))\n",
     r"DataConfig has no field 'heigth' \(fields: augment, clahe_clip_limit, clahe_tiles, dataset, enhance, "
     r"frame_offsets, height"),
    ("def get_config(:\n", r"line 1: "),
    ("x = 1\n", r"defines no get_config\(\)"),
    ("def get_config():\n  return {'name': 'x'}\n", r"get_config\(\) returned a dict, expected a config\.Config"),
    ("from delightmono_jax import config\ndef get_config():\n  return config.Config(name=3)\n",
     r"name=3 \(expected a string\)"),
])
def test_a_broken_config_file_is_one_line(capsys, tmp_path, synthetic, text, pattern):
  path = tmp_path / "broken.py"
  path.write_text(text)
  refused(capsys, train_argv(str(path), synthetic, tmp_path / "w"), pattern)
  assert not (tmp_path / "w").exists()


def test_debug_keeps_the_traceback_and_a_real_bug_is_not_hidden(tmp_path, config_file, synthetic, monkeypatch):
  with pytest.raises(UserError, match="train.batch_size=0"):
    main(["--debug", *train_argv(config_file, synthetic, tmp_path / "w", "train.batch_size=0")])

  def bug(*args, **kwargs):
    raise KeyError("a bug")
  monkeypatch.setattr(run_dir, "check_start", bug)
  with pytest.raises(KeyError, match="a bug"):
    main(train_argv(config_file, synthetic, tmp_path / "w"))


# --- defaults follow the dataset ----------------------------------------------------------------------------
def test_protocol_and_depth_range_follow_the_dataset_unless_set(config_file):
  synthetic = config.load_config(config_file)
  assert (synthetic.data.protocol, synthetic.model.min_depth, synthetic.model.max_depth) == ("synthetic", 0.1, 100.0)
  for dataset, protocol in (("scared", "scared_af"), ("hamlyn", "hamlyn_endodac"), ("folder", "scared_af")):
    cfg = config.load_config(config_file, [f"data.dataset={dataset}"])
    assert (cfg.data.protocol, cfg.model.max_depth) == (protocol, 150.0), dataset
  chosen = config.load_config(config_file, ["data.dataset=scared", "data.protocol=synthetic", "model.max_depth=80"])
  assert (chosen.data.protocol, chosen.model.max_depth) == ("synthetic", 80.0)
  # resolving is idempotent, and the default and its resolved value are one model (existing checkpoints match)
  assert config.resolve(synthetic) == synthetic
  assert config.model_fingerprint(config.Config()) == config.model_fingerprint(config.resolve(config.Config()))
  assert config.model_fingerprint(config.Config()) == "16e1711654bd26ca"   # the fingerprint before max_depth=0


def test_a_real_data_run_from_random_weights_warns_and_records_resolved_values(capsys, tmp_path, config_file):
  data = data_trees.make_scared_prepared(str(tmp_path / "scared"), frames=6, height=SIZE, width=SIZE)
  workdir = tmp_path / "w"
  assert main(train_argv(config_file, data, workdir, "data.dataset=scared", "train.max_steps=1",
                             "train.validate=false")) == 0
  err = capsys.readouterr().err
  assert "random weights" in err and "delightmono import-weights" in err and "train.init_weights=" in err
  assert "protocol scared_af, depth range 0.1-150" in err
  saved = json.loads((workdir / "config.json").read_text())
  assert (saved["data"]["protocol"], saved["model"]["max_depth"]) == ("scared_af", 150.0)
  assert saved["data"]["path"] == str(pathlib.Path(data).absolute())


def test_training_validation_final_and_standalone_evaluation_use_one_protocol(capsys, tmp_path, trained, synthetic):
  workdir = copy_run(trained, tmp_path)
  assert main(["evaluate", "--checkpoint", workdir, "--data", synthetic, "--out", tmp_path / "standalone",
                   "--no-pose"]) == 0
  assert "evaluating 6 frames of split 'test'" in capsys.readouterr().err
  from delightmono_jax.train import final_eval, loop
  from delightmono_jax.train.checkpoint import restore_for_inference
  cfg, variables = restore_for_inference(workdir)
  state = types.SimpleNamespace(params={g: v["params"] for g, v in variables.items()},
                                batch_stats={g: v["batch_stats"] for g, v in variables.items() if "batch_stats" in v})
  result = loop.TrainResult(state, cfg, workdir, [], [], 0)
  final = final_eval.evaluate_test_split(result, synthetic)
  standalone = json.loads((tmp_path / "standalone.json").read_text())
  assert final["depth"]["protocol"] == standalone["depth"]["protocol"]
  assert final["depth"]["protocol"]["name"] == cfg.data.protocol == "synthetic"
  assert final["depth"]["metrics"] == pytest.approx(standalone["depth"]["metrics"])


# --- paths --------------------------------------------------------------------------------------------------
def test_relative_paths_work_for_every_command(capsys, tmp_path, monkeypatch, config_file, synthetic):
  monkeypatch.chdir(tmp_path)
  shutil.copytree(synthetic, "data")
  assert main(train_argv(config_file, "data", "runs/rel")) == 0
  assert (tmp_path / "runs/rel/checkpoints/2").is_dir()
  assert main(["evaluate", "--checkpoint", "runs/rel", "--data", "data", "--out", "eval/rel", "--no-pose"]) == 0
  assert (tmp_path / "eval/rel.json").is_file()
  frames = data_trees.make_folder("frames", frames=3, height=SIZE, width=SIZE)
  assert main(["predict", "--checkpoint", "runs/rel/checkpoints/1", "--input", frames, "--out", "pred"]) == 0
  assert len(list((tmp_path / "pred" / "depth").iterdir())) == 3


# --- faults -------------------------------------------------------------------------------------------------
def test_resume_refuses_changed_data_or_training_settings_unless_allowed(capsys, tmp_path, trained, config_file,
                                                                        synthetic):
  workdir = copy_run(trained, tmp_path)
  for override, name in (("train.batch_size=4", "train.batch_size: 2 -> 4"), ("data.height=64", "data.height"),
                         ("data.frame_offsets=(0,-2,2)", "data.frame_offsets"), ("loss.beta=0.3", "loss.beta")):
    refused(capsys, train_argv(config_file, synthetic, workdir, "--resume", "train.max_steps=3", override),
            rf"--resume: this config changes .*{name}.*--allow-config-change", unchanged=[workdir])
  other_data = shutil.copytree(synthetic, tmp_path / "other_data")
  refused(capsys, train_argv(config_file, other_data, workdir, "--resume", "train.max_steps=3"),
          r"data\.path: .*other_data", unchanged=[workdir])
  assert main(train_argv(config_file, synthetic, workdir, "--resume", "train.max_steps=3", "loss.beta=0.3",
                             "--allow-config-change")) == 0
  err = capsys.readouterr().err
  assert "resuming with changed settings (recorded in config.json): loss.beta: 0.2 -> 0.3" in err
  assert "train.max_steps: 2 -> 3" in err
  assert json.loads((workdir / "config.json").read_text())["loss"]["beta"] == 0.3


def test_resume_into_another_train_state_is_refused_and_moves_no_checkpoint(capsys, tmp_path, trained, config_file,
                                                                            synthetic):
  # L_rec and L_ratio off leave the reflectance and illumination nets without a term: their optimiser states
  # differ from the saved ones, so no checkpoint of the run can be loaded into this state
  workdir = copy_run(trained, tmp_path)
  refused(capsys, train_argv(config_file, synthetic, workdir, "--resume", "--allow-config-change", "train.max_steps=3",
                             "loss.use_reconstruction=false", "loss.use_ratio=false"),
          r"checkpoint .*checkpoints/2 holds another train state than this config builds: \d+ arrays only in the "
          r"checkpoint \(first: opt_state/inner_states/illumination/.*The checkpoint is untouched", unchanged=[workdir])
  assert sorted(p.name for p in (workdir / "checkpoints").iterdir()) == ["1", "2"]
  refused(capsys, train_argv(config_file, synthetic, workdir, "--resume", "train.max_steps=3",
                             "train.pose_source=ground_truth"),
          r"--resume: this config changes .*train\.pose_source: 'network' -> 'ground_truth'", unchanged=[workdir])


def test_resume_of_another_model_is_refused(capsys, tmp_path, trained, config_file, synthetic):
  workdir = copy_run(trained, tmp_path)
  refused(capsys, train_argv(config_file, synthetic, workdir, "--resume", "model.pose_scale=0.001",
                             "train.max_steps=3"), r"different model config", unchanged=[workdir])


def test_a_fresh_run_refuses_a_trained_workdir(capsys, tmp_path, trained, config_file, synthetic):
  workdir = copy_run(trained, tmp_path)
  refused(capsys, train_argv(config_file, synthetic, workdir), r"already holds checkpoints; pass --resume",
          unchanged=[workdir])


@pytest.mark.parametrize("damage", ["garbage", "truncated", "deleted"])
def test_a_damaged_checkpoint_is_refused_by_inference_and_skipped_by_resume(capsys, tmp_path, trained, config_file,
                                                                           synthetic, damage):
  workdir = copy_run(trained, tmp_path)
  victim = largest_file(workdir / "checkpoints" / "2")
  if damage == "garbage":
    data = bytearray(victim.read_bytes())
    data[len(data) // 2: len(data) // 2 + 64] = os.urandom(64)
    victim.write_bytes(bytes(data))
  elif damage == "truncated":
    victim.write_bytes(victim.read_bytes()[: victim.stat().st_size // 2])
  else:
    victim.unlink()
  frames = data_trees.make_folder(str(tmp_path / "frames"), frames=2, height=SIZE, width=SIZE)
  name = victim.name
  refused(capsys, ["evaluate", "--checkpoint", workdir, "--data", synthetic, "--out", tmp_path / "e"],
          rf"checkpoint .*checkpoints/2 is damaged: .*{name}", unchanged=[workdir])
  refused(capsys, ["predict", "--checkpoint", workdir, "--input", frames, "--out", tmp_path / "p"],
          rf"checkpoint .*checkpoints/2 is damaged: .*{name}.*; pass an older step directory \(.*checkpoints/1\)$",
          unchanged=[workdir])
  assert not (tmp_path / "p").exists() and not list(tmp_path.glob("e.*"))
  assert main(train_argv(config_file, synthetic, workdir, "--resume", "train.max_steps=3")) == 0
  err = capsys.readouterr().err
  assert "resuming from checkpoint 1, the newest intact one; moved aside as damaged: 2 -> damaged-2" in err
  assert (workdir / "checkpoints" / "damaged-2").is_dir() and (workdir / "checkpoints" / "3").is_dir()
  steps = [json.loads(line)["step"] for line in (workdir / "metrics.jsonl").read_text().splitlines()]
  assert steps == [1, 2, 3, 3]    # the rows of step 2 logged before the damage are gone; 3: training, validation


def test_a_failed_save_keeps_the_previous_checkpoint_and_resume_continues_without_duplicate_rows(
    capsys, tmp_path, config_file, synthetic, monkeypatch):
  from delightmono_jax.train.checkpoint import ocp
  workdir = tmp_path / "w"
  real = ocp.v1.training.Checkpointer.save_checkpointables

  def disk_full_at_step_2(self, step, *args, **kwargs):
    if step == 2:
      raise OSError(errno.ENOSPC, "No space left on device")
    return real(self, step, *args, **kwargs)
  monkeypatch.setattr(ocp.v1.training.Checkpointer, "save_checkpointables", disk_full_at_step_2)
  refused(capsys, train_argv(config_file, synthetic, workdir, "train.validate=false"),
          r"could not save checkpoint 2 .*No space left on device.*then --resume")
  assert [json.loads(line)["step"] for line in (workdir / "metrics.jsonl").read_text().splitlines()] == [1, 2]
  monkeypatch.undo()
  assert main(train_argv(config_file, synthetic, workdir, "--resume", "train.validate=false")) == 0
  steps = [json.loads(line)["step"] for line in (workdir / "metrics.jsonl").read_text().splitlines()]
  assert steps == [1, 2]


def test_resume_after_a_first_save_that_failed_does_not_restart_silently(capsys, tmp_path, config_file, synthetic):
  workdir = tmp_path / "w"
  workdir.mkdir()
  (workdir / "config.json").write_text("{}")
  (workdir / "metrics.jsonl").write_text('{"step": 1, "loss": 1.0}\n')
  refused(capsys, train_argv(config_file, synthetic, workdir, "--resume"),
          r"--resume: the run in .* saved no checkpoint .*run without --resume", unchanged=[workdir])


def test_a_full_or_read_only_workdir_is_refused_before_training(capsys, tmp_path, config_file, synthetic,
                                                                monkeypatch):
  monkeypatch.setattr(run_dir.shutil, "disk_usage", lambda path: types.SimpleNamespace(free=1024))
  refused(capsys, train_argv(config_file, synthetic, tmp_path / "full"), r"has 0 MiB free, but one checkpoint")
  assert not (tmp_path / "full" / "checkpoints").exists() and not (tmp_path / "full" / "metrics.jsonl").exists()
  monkeypatch.undo()

  def read_only(self, data):
    raise PermissionError(errno.EROFS, "Read-only file system")
  monkeypatch.setattr(pathlib.Path, "write_bytes", read_only)
  refused(capsys, train_argv(config_file, synthetic, tmp_path / "ro"), r"workdir .*ro is not writable \(Read-only")


def test_a_run_that_skipped_most_steps_fails_and_counts_them(capsys, tmp_path, config_file, synthetic, monkeypatch):
  monkeypatch.setattr(models, "build_networks",
                      lambda m, remat="none": build_tiny_networks(m)._replace(reflectance=_NaNReflectance()))
  workdir = tmp_path / "w"
  refused(capsys, train_argv(config_file, synthetic, workdir, "optim.skip_nonfinite=true", "train.validate=false"),
          r"2 of 2 steps were skipped as non-finite .*saved to .*lower optim.learning_rate")
  rows = [json.loads(line) for line in (workdir / "metrics.jsonl").read_text().splitlines()]
  assert [r["skipped_steps"] for r in rows] == [1, 2]
  refused(capsys, train_argv(config_file, synthetic, tmp_path / "stop", "train.validate=false"),
          r"step 1: non-finite .*pe_reflectance.*the state before this step was saved")


def test_batch_not_divisible_by_the_devices(capsys, tmp_path, config_file, synthetic, monkeypatch):
  from delightmono_jax.train import sharding
  monkeypatch.setattr(sharding, "make_mesh", lambda: types.SimpleNamespace(devices=np.empty(3)))
  refused(capsys, train_argv(config_file, synthetic, tmp_path / "w"),
          r"train\.batch_size=2 is not divisible by the 3 devices")
  assert not (tmp_path / "w").exists()


def test_a_pth_with_pickled_code_is_refused_and_never_run(capsys, tmp_path):
  torch = pytest.importorskip("torch")
  marker = tmp_path / "marker"

  class Payload:
    def __reduce__(self):
      return (open, (str(marker), "w"))
  torch.save({"conv1.weight": torch.zeros(1), "evil": Payload()}, tmp_path / "evil.pth")
  assert not marker.exists()
  refused(capsys, ["import-weights", "--encoder", tmp_path / "evil.pth", "--out", tmp_path / "out"],
          r"evil\.pth' is not a plain torch state dict: it is damaged, or holds pickled objects other than tensors")
  assert not marker.exists() and not (tmp_path / "out").exists()


# --- bad files ----------------------------------------------------------------------------------------------
@pytest.mark.parametrize("num_workers", [0, pytest.param(1, marks=pytest.mark.slow)])
def test_a_corrupt_frame_is_named_even_from_a_grain_worker(capsys, tmp_path, config_file, synthetic, num_workers):
  data = shutil.copytree(synthetic, tmp_path / "data")
  bad = data / "seq_000" / "rgb" / "000003.png"
  bad.write_bytes(b"not a png")
  refused(capsys, train_argv(config_file, data, tmp_path / "w", f"data.num_workers={num_workers}"),
          rf"frame '{bad}' cannot be decoded as an image \(named by .*train_files.txt:\d\)", unchanged=[data])


@pytest.mark.parametrize("case, pattern", [
    ("transposed", r"gt_depths.npz' is 32x40 \(HxW\), but the frames of sequence 'dataset1/keyframe1' are 40x32"),
    ("smaller", r"gt_depths.npz' is 20x16 \(HxW\), but the frames .* are 40x32"),
    ("fewer", r"holds 2 depth maps, but split file .*test_files.txt' lists 3 samples"),
    ("key", r"gt_depths.npz' has no key 'data' \(keys: depth\)"),
    ("one_d", r"'data' has shape \(3,\), expected \[N, H, W\]"),
    ("missing", r"split 'test' of .* has no ground-truth depth \(expected .*splits/gt_depths.npz\)"),
])
def test_bad_scared_ground_truth_is_refused(capsys, tmp_path, trained, case, pattern):
  data = pathlib.Path(data_trees.make_scared_prepared(str(tmp_path / "scared"), frames=5, height=40, width=32))
  gt_file = data / "splits" / "gt_depths.npz"
  gt = np.load(gt_file)["data"]
  changed = {"transposed": {"data": gt.transpose(0, 2, 1)}, "smaller": {"data": gt[:, :20, :16]},
             "fewer": {"data": gt[:2]}, "key": {"depth": gt}, "one_d": {"data": gt[:, 0, 0]}}
  if case == "missing":
    gt_file.unlink()
  else:
    np.savez(gt_file, **changed[case])
  refused(capsys, ["evaluate", "--checkpoint", trained, "--data", data, "--dataset", "scared", "--out",
                   tmp_path / "e"], pattern, unchanged=[data, trained])
  assert not list(tmp_path.glob("e.*"))


@pytest.mark.parametrize("case, pattern", [
    ("corrupt", r"ground-truth depth '.*000003.npy' cannot be read as a .npy array"),
    ("missing", r"ground-truth depth '.*000003.npy' does not exist"),
    ("split", r"split file '.*nosuch_files.txt' does not exist"),
])
def test_bad_synthetic_ground_truth_and_missing_split(capsys, tmp_path, trained, synthetic, case, pattern):
  data = shutil.copytree(synthetic, tmp_path / "data")
  depth = data / "seq_001" / "depth" / "000003.npy"
  if case == "corrupt":
    depth.write_bytes(b"\x93NUMPY garbage")
  elif case == "missing":
    depth.unlink()
  split = "nosuch" if case == "split" else "test"
  refused(capsys, ["evaluate", "--checkpoint", trained, "--data", data, "--split", split, "--no-pose"], pattern,
          unchanged=[data, trained])


@pytest.mark.parametrize("change, pattern", [
    ({"fx": float("nan")}, r"fx must be finite numbers"),
    ({"fy": float("inf")}, r"fy must be finite numbers"),
    ({"fx": -0.8}, r"fx, fy, width, height must be positive"),
    ({"fx": 300.0}, r"normalised fx=300, fy=1 are implausible"),
    ({"cx": 2.5}, r"cx=2.5, cy=0.5 lie outside the image"),
    ({"width": 64, "height": 64, "fx": 1.0}, r"video .* has 32x48 frames, but intrinsics file .* measured at 64x64"),
    ({"fx": 0.3}, r"fx / fy in pixels is 0.45 \(expected about 1"),
    ({"fx": "0.8"}, r"field 'fx' must be a number, got '0.8'"),
    ({"cy": True}, r"field 'cy' must be a number, got True"),
    ({"width": 48.5}, r"field 'width' must be a whole number of pixels > 0, got 48.5"),
    ({"height": -32}, r"field 'height' must be a whole number of pixels > 0, got -32"),
    ({"normalized": "no"}, r"field 'normalized' must be true or false, got 'no'"),
])
def test_bad_intrinsics_are_refused_by_prepare_video(capsys, tmp_path, change, pattern):
  video = data_trees.make_video(str(tmp_path / "in" / "clip.avi"), frames=3, height=32, width=48)
  intrinsics = tmp_path / "in" / "intrinsics.json"
  values = {"fx": 0.8, "fy": 1.0, "cx": 0.5, "cy": 0.5, "width": 48, "height": 32, **change}
  intrinsics.write_text(json.dumps(values))
  refused(capsys, ["prepare", "video", "--video", video, "--intrinsics", intrinsics, "--out", tmp_path / "out"],
          pattern, unchanged=[tmp_path / "in"])
  assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("flags, pattern", [
    ([], r"needs the camera: --intrinsics FILE \(a calibration\), or --fov-deg DEG .* or --focal-px PX"),
    (["--fov-deg", "70", "--focal-px", "300"], r"give one of --intrinsics, --fov-deg, --focal-px \(got --fov-deg, "
                                               r"--focal-px\)"),
    (["--fov-deg", "180"], r"--fov-deg 180: expected a horizontal field of view between 0 and 180 degrees"),
    (["--fov-deg", "nan"], r"--fov-deg nan: expected"),
    (["--focal-px", "-3"], r"--focal-px -3: expected a focal length > 0"),
    (["--focal-px", "1"], r"--focal-px 1 gives an implausible camera for the 48x32 frames: normalised fx=0.0208"),
    (["--fov-deg", "60", "--mask", "nosuch.png"], r"mask file 'nosuch.png' does not exist"),
])
def test_prepare_video_without_a_calibration_checks_what_it_assumes(capsys, tmp_path, flags, pattern):
  video = data_trees.make_video(str(tmp_path / "in" / "clip.avi"), frames=3, height=32, width=48)
  refused(capsys, ["prepare", "video", "--video", video, "--out", tmp_path / "out", *flags], pattern,
          unchanged=[tmp_path / "in"])
  assert not (tmp_path / "out").exists()


def test_prepare_video_refuses_a_non_empty_folder_and_overwrite_replaces_only_frames(capsys, tmp_path):
  video = data_trees.make_video(str(tmp_path / "in" / "clip.avi"), frames=4, height=32, width=48)
  out = tmp_path / "out"
  out.mkdir()
  for name in ("000000.png", "old_0001.jpg"):
    cv2.imwrite(str(out / name), np.zeros((8, 8, 3), np.uint8))
  (out / "notes.txt").write_text("mine")
  argv = ["prepare", "video", "--video", video, "--intrinsics", tmp_path / "in" / "intrinsics.json", "--out", out]
  refused(capsys, argv, r"--out .* is not empty \(3 entries.*pass --overwrite", unchanged=[out])
  assert main(argv + ["--overwrite"]) == 0
  assert sorted(p.name for p in out.iterdir()) == ["000000.png", "000001.png", "000002.png", "000003.png",
                                                   "intrinsics.json", "mask.png", "notes.txt"]
  assert cv2.imread(str(out / "000000.png")).shape == (32, 48, 3)


def test_mixed_frame_sizes_and_a_corrupt_frame_for_predict(capsys, tmp_path, trained):
  frames = pathlib.Path(data_trees.make_folder(str(tmp_path / "frames"), frames=3, height=SIZE, width=SIZE))
  cv2.imwrite(str(frames / "frame_0009.png"), np.zeros((20, 20, 3), np.uint8))
  refused(capsys, ["predict", "--checkpoint", trained, "--input", frames, "--out", tmp_path / "p"],
          r"frame_0009.png is 20x20 but frame_0000.png is 32x32", unchanged=[frames, trained])
  (frames / "frame_0009.png").write_bytes(b"garbage")
  refused(capsys, ["predict", "--checkpoint", trained, "--input", frames, "--out", tmp_path / "p"],
          r"frame '.*frame_0009.png' cannot be decoded as an image", unchanged=[frames, trained])
  assert not (tmp_path / "p").exists()


@pytest.mark.parametrize("name, content, pattern", [
    ("w.safetensors", b"\xff" * 64, r"w.safetensors' is not a readable .safetensors file"),
    ("w.npz", b"PK not a zip", r"w.npz' is not a readable .npz file"),
    ("w.bin", b"", r"got suffix '.bin', expected one of .npz, .safetensors, .pth, .pt"),
])
def test_bad_weight_files_are_one_line(capsys, tmp_path, name, content, pattern):
  (tmp_path / name).write_bytes(content)
  refused(capsys, ["import-weights", "--encoder", tmp_path / name, "--out", tmp_path / "out"], pattern)
  assert not (tmp_path / "out").exists()


def test_init_weights_that_are_not_a_checkpoint(capsys, tmp_path, config_file, synthetic):
  (tmp_path / "weights").mkdir()
  (tmp_path / "weights" / "junk").write_text("junk")
  refused(capsys, train_argv(config_file, synthetic, tmp_path / "w", f"train.init_weights={tmp_path / 'weights'}"),
          r"weights' is not a readable `delightmono import-weights` checkpoint")


# --- progress and outputs -----------------------------------------------------------------------------------
def test_training_reports_every_phase_and_results_are_group_readable(capsys, tmp_path, config_file, synthetic):
  previous = os.umask(0o022)
  try:
    assert main(train_argv(config_file, synthetic, tmp_path / "w", "train.evaluate_test=true")) == 0
  finally:
    os.umask(previous)
  err = capsys.readouterr().err
  for phase in ("loading the data: synthetic at", "compiling the train step", "step 1 done in",
                "validating at step 2 on", "evaluating 6 frames of split 'test'"):
    assert phase in err, phase
  for name in ("test.json", "test.csv"):
    assert (tmp_path / "w" / "eval" / name).stat().st_mode & 0o777 == 0o644


def test_the_eta_counts_from_the_end_of_the_compiling_first_step(tmp_path, monkeypatch):
  clock = iter([0.0, 60.0, 62.0])       # created, first step done after 60 s of compiling, step 3 two seconds later
  monkeypatch.setattr(logger_lib.time, "perf_counter", lambda: next(clock))
  stream = types.SimpleNamespace(text="", write=lambda s: setattr(stream, "text", stream.text + s), flush=lambda: 0)
  log = logger_lib.Logger(tmp_path, total_steps=103, stream=stream)
  log.first_step_done(1)
  log.progress(3, 0.5, 0)
  log.close()
  assert "step 1 done in 60.0 s (compiling included)" in stream.text
  assert "1.00 steps/s | ETA 00:01:40" in stream.text      # (103 - 3) steps at (3 - 1) / 2 s


@pytest.mark.slow
def test_a_partial_synthetic_render_is_rendered_again_by_train(capsys, tmp_path, config_file, monkeypatch):
  monkeypatch.setenv("DELIGHTMONO_CACHE", str(tmp_path / "cache"))
  partial = tmp_path / "cache" / "synthetic" / "tiny-32x32-seed0"
  (partial / "seq_000" / "rgb").mkdir(parents=True)
  (partial / "seq_000" / "rgb" / "000000.png").write_bytes(b"half")
  argv = ["train", "--config", config_file, "--workdir", tmp_path / "w", "data.synthetic_preset=tiny",
          "train.max_steps=1", "train.validate=false"]
  assert main(argv) == 0
  err = capsys.readouterr().err
  assert f"{partial} holds an incomplete or outdated render: rendering it again" in err
  assert f"rendering the synthetic tiny dataset at 32x32 into {partial}" in err
  assert (partial / "manifest.json").is_file()


KILL_SCRIPT = '''
import os, pathlib, signal, sys, threading, time
sys.path.insert(0, {repo!r})
import tests.conftest
from delightmono_jax import models
from delightmono_jax.train import checkpoint
from tests.tiny_networks import build_tiny_networks
models.build_networks = build_tiny_networks
save = checkpoint.Checkpoints.save

def save_then_die_in_the_next(self, state, *args, **kwargs):
  if int(state.step) == 2:
    def kill_when_writing():
      while not any(".orbax-checkpoint-tmp" in p.name for p in self.directory.iterdir()):
        time.sleep(0.001)
      os.kill(os.getpid(), signal.SIGKILL)
    threading.Thread(target=kill_when_writing, daemon=True).start()
  return save(self, state, *args, **kwargs)
checkpoint.Checkpoints.save = save_then_die_in_the_next
from delightmono_jax import cli
cli.main(sys.argv[1:])
'''


@pytest.mark.slow
def test_kill_9_during_a_checkpoint_write_keeps_the_previous_one_and_resume_continues(tmp_path, config_file,
                                                                                   synthetic):
  script = tmp_path / "die.py"
  script.write_text(KILL_SCRIPT.format(repo=str(pathlib.Path(__file__).resolve().parent.parent)))
  workdir = tmp_path / "w"
  argv = train_argv(config_file, synthetic, str(workdir), "train.keep_checkpoints=1", "train.validate=false",
                    "train.max_steps=3")
  run = subprocess.run([sys.executable, str(script), *argv], capture_output=True, text=True, timeout=300)
  assert run.returncode == -signal.SIGKILL, run.stderr[-2000:]
  assert (workdir / "checkpoints" / "1").is_dir() and not (workdir / "checkpoints" / "2").exists()
  assert main([*argv, "--resume"]) == 0
  assert (workdir / "checkpoints" / "3").is_dir()
