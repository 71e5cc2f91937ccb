"""The training loop on a tiny dataset: exact resume, refusal of another model config, the non-finite guard."""
import dataclasses
import json
import multiprocessing
import os
import pathlib
import shutil
import signal
import time

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from delightmono_jax import config as config_lib
from delightmono_jax.models import init_variables
from delightmono_jax.data import pipeline
from delightmono_jax.train import interrupt, loop, loss_terms
from delightmono_jax.train.checkpoint import CheckpointMismatchError, Checkpoints, restore_for_inference
from delightmono_jax.train.state import TrainState
from tests import data_trees
from tests.tiny_networks import TinyReflectance, tiny_networks


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
  return str(data_trees.make_synthetic(str(tmp_path_factory.mktemp("synthetic")), sequences=2, frames=10, height=32,
                                       width=32))


def _cfg(max_steps, **train):
  cfg = config_lib.Config(name="loop_test")
  return dataclasses.replace(
      cfg, data=dataclasses.replace(cfg.data, height=32, width=32, augment=True),
      train=dataclasses.replace(cfg.train, **{**dict(batch_size=2, max_steps=max_steps, log_every=1, image_every=3,
                                                     checkpoint_every=2, val_max_batches=1), **train}))


def _params(state):
  return jax.tree.map(np.asarray, jax.device_get(state.params))


def _assert_same_params(a, b):
  for x, y in zip(jax.tree.leaves(_params(a.state)), jax.tree.leaves(_params(b.state)), strict=True):
    np.testing.assert_allclose(x, y, rtol=1e-6, atol=1e-7)


def _checkpoint_steps(workdir) -> list[str]:
  return sorted(p.name for p in (workdir / "checkpoints").iterdir() if p.name.isdigit())


@pytest.fixture(scope="module")
def whole(dataset, tmp_path_factory):
  """An uninterrupted 6-step run, logging every step."""
  return loop.train(_cfg(6), tmp_path_factory.mktemp("whole"), dataset, networks=tiny_networks())


def test_interrupted_and_resumed_run_ends_with_the_same_parameters_with_another_worker_count(dataset, whole, tmp_path):
  networks = tiny_networks()
  loop.train(_cfg(3), tmp_path / "split", dataset, networks=networks)
  cfg = _cfg(6)   # resumed with data worker processes, the first part without: the same batches
  cfg = dataclasses.replace(cfg, data=dataclasses.replace(cfg.data, num_workers=2))
  resumed = loop.train(cfg, tmp_path / "split", dataset, resume=True, networks=networks)
  assert int(resumed.state.step) == 6 and resumed.history[0]["step"] == 4
  _assert_same_params(whole, resumed)
  # the logged losses of steps 4..6 are the same too: the resumed run saw the same batches
  np.testing.assert_allclose([h["loss"] for h in whole.history[3:]], [h["loss"] for h in resumed.history], rtol=1e-5)
  # validation ran at the end of the epoch (4 steps) and of the run, with the loss terms by name
  assert [v["step"] for v in whole.validation] == [4, 6] and "val/pe_image" in whole.validation[0]
  assert (whole.workdir / "metrics.jsonl").read_text().count("\n") >= 6
  # run_info.json: the resumed start, the first one kept
  info = json.loads((tmp_path / "split" / "run_info.json").read_text())
  assert info["start_step"] == 3 and [p["start_step"] for p in info["previous"]] == [0]


def test_sigterm_stops_at_the_step_boundary_saved_and_the_resumed_run_is_exact(dataset, whole, tmp_path, monkeypatch):
  first_step_done = loop.Logger.first_step_done

  def terminate(self, step):
    first_step_done(self, step)
    os.kill(os.getpid(), signal.SIGTERM)

  monkeypatch.setattr(loop.Logger, "first_step_done", terminate)
  before = signal.getsignal(signal.SIGTERM)
  with pytest.raises(interrupt.Interrupted, match="SIGTERM") as stopped:
    loop.train(_cfg(6), tmp_path / "w", dataset, networks=tiny_networks())
  assert stopped.value.signum == signal.SIGTERM and signal.getsignal(signal.SIGTERM) is before
  # step 1 saved although checkpoint_every is 2: the step the signal arrived in, finished
  assert _checkpoint_steps(tmp_path / "w") == ["1"]
  monkeypatch.setattr(loop.Logger, "first_step_done", first_step_done)
  resumed = loop.train(_cfg(6), tmp_path / "w", dataset, resume=True, networks=tiny_networks())
  assert resumed.history[0]["step"] == 2
  _assert_same_params(whole, resumed)


def _ignores_sigint(pid: int) -> bool:
  """The kernel's record of the process (Linux): bit SIGINT - 1 of its mask of ignored signals."""
  line = next(l for l in pathlib.Path(f"/proc/{pid}/status").read_text().splitlines() if l.startswith("SigIgn:"))
  return bool(int(line.split()[1], 16) >> (signal.SIGINT - 1) & 1)


@pytest.mark.skipif(not os.path.exists("/proc/self/status"), reason="reads signal masks from /proc (Linux)")
def test_ctrl_c_to_the_whole_process_group_with_data_workers_stops_saved_and_resumes_exactly(
    dataset, whole, tmp_path, monkeypatch, python_signal_handlers):
  """A terminal's Ctrl-C reaches grain's worker processes too (``data.num_workers``): they ignore it, the loop
  stops at the step boundary, saved, and the resumed run (its batches from new workers) is the uninterrupted one."""
  first_step_done = loop.Logger.first_step_done

  def ctrl_c(self, step):
    first_step_done(self, step)
    workers = multiprocessing.active_children()
    assert len(workers) == 2
    deadline = time.monotonic() + 60
    while not all(_ignores_sigint(w.pid) for w in workers):   # each worker's set-up has run
      assert time.monotonic() < deadline, "a data worker does not ignore SIGINT"
      time.sleep(0.1)
    for pid in (os.getpid(), *(w.pid for w in workers)):
      os.kill(pid, signal.SIGINT)

  monkeypatch.setattr(loop.Logger, "first_step_done", ctrl_c)
  cfg = _cfg(6)
  cfg = dataclasses.replace(cfg, data=dataclasses.replace(cfg.data, num_workers=2))
  with pytest.raises(interrupt.Interrupted, match="SIGINT"):
    loop.train(cfg, tmp_path / "w", dataset, networks=tiny_networks())
  assert _checkpoint_steps(tmp_path / "w") == ["1"] and not multiprocessing.active_children()
  monkeypatch.setattr(loop.Logger, "first_step_done", first_step_done)
  _assert_same_params(whole, loop.train(cfg, tmp_path / "w", dataset, resume=True, networks=tiny_networks()))


class _WorkersGone:
  """The data iterator when a process group's SIGTERM, reaching grain's workers too, arrives while the loop waits
  for batch ``fails_at`` (``signal_first``): the batch fails as grain's does when a worker has died."""

  def __init__(self, inner, fails_at: int, signal_first: bool):
    self.inner, self.calls, self.fails_at, self.signal_first = inner, 0, fails_at, signal_first

  def __next__(self):
    self.calls += 1
    if self.calls == self.fails_at:
      if self.signal_first:
        os.kill(os.getpid(), signal.SIGTERM)
      raise RuntimeError("Worker process was terminated unexpectedly with exit code 1")
    return next(self.inner)

  def __getattr__(self, name):   # close
    return getattr(self.inner, name)


def test_a_batch_failing_after_a_stop_signal_ends_the_run_saved_at_the_step_boundary(
    dataset, whole, tmp_path, monkeypatch, python_signal_handlers):
  train_iterator = pipeline.train_iterator
  monkeypatch.setattr(pipeline, "train_iterator", lambda *a, **k: _WorkersGone(train_iterator(*a, **k), 3, True))
  with pytest.raises(interrupt.Interrupted, match="SIGTERM"):
    loop.train(_cfg(6), tmp_path / "w", dataset, networks=tiny_networks())
  assert _checkpoint_steps(tmp_path / "w") == ["2"]   # saved at step 2 (checkpoint_every), not saved twice
  monkeypatch.setattr(pipeline, "train_iterator", train_iterator)
  _assert_same_params(whole, loop.train(_cfg(6), tmp_path / "w", dataset, resume=True, networks=tiny_networks()))
  # without a stop request the failure is the data's, and it is raised
  monkeypatch.setattr(pipeline, "train_iterator", lambda *a, **k: _WorkersGone(train_iterator(*a, **k), 2, False))
  with pytest.raises(RuntimeError, match="Worker process"):
    loop.train(_cfg(6), tmp_path / "other", dataset, networks=tiny_networks())


def test_logged_scalars_are_window_means_and_the_run_records_what_ran(dataset, whole, tmp_path):
  every = whole
  windowed = loop.train(_cfg(6, log_every=3), tmp_path / "windowed", dataset, networks=tiny_networks())
  assert [h["step"] for h in windowed.history] == [3, 6] and [h["log_window"] for h in windowed.history] == [3, 3]
  for row, steps in zip(windowed.history, (every.history[:3], every.history[3:])):
    for key in ("loss", "loss/pe_image", "loss/smoothness"):
      np.testing.assert_allclose(row[key], np.mean([h[key] for h in steps]), rtol=1e-5, err_msg=key)
  info = json.loads((tmp_path / "windowed" / "run_info.json").read_text())
  assert info["start_step"] == 0 and info["libraries"]["jax"] == jax.__version__ and info["command"]
  assert info["devices"][0]["platform"] == "cpu" and len(info["package"]["commit"]) >= 7
  events = b"".join(p.read_bytes() for p in (tmp_path / "windowed" / "tensorboard").iterdir())
  assert b"_hparams_/experiment" in events and b"optim.learning_rate" in events   # the config as hyperparameters


def test_a_second_run_differing_only_in_run_settings_runs_the_compiled_step_without_tracing(dataset, tmp_path,
                                                                                             monkeypatch):
  traced = []
  compute_terms = loss_terms.compute_terms
  monkeypatch.setattr(loss_terms, "compute_terms", lambda *a, **k: traced.append(1) or compute_terms(*a, **k))
  loop.compiled_functions.cache_clear()   # what the module's other runs built
  cfg = _cfg(2)
  first = loop.train(cfg, tmp_path / "a", dataset, networks=tiny_networks())
  assert len(traced) == 2   # the train step and the validation terms
  cfg = dataclasses.replace(cfg, name="another", train=dataclasses.replace(cfg.train, max_steps=3, seed=1,
                                                                           log_every=3, checkpoint_every=3))
  second = loop.train(cfg, tmp_path / "b", dataset, networks=tiny_networks())
  assert len(traced) == 2 and int(second.state.step) == 3
  assert not np.array_equal(*(jax.tree.leaves(_params(r.state))[0] for r in (first, second)))   # own seed, steps


def test_training_commits_lists_each_start_s_commit_once(tmp_path):
  from delightmono_jax.train import run_info
  assert run_info.training_commits(tmp_path) == []
  entry = lambda commit: {"package": {"commit": commit}}  # noqa: E731
  (tmp_path / "run_info.json").write_text(json.dumps({**entry("c3"), "previous": [entry("c1"), entry("c1"),
                                                                                   entry("c2")]}))
  assert run_info.training_commits(tmp_path) == ["c1", "c2", "c3"]
  (tmp_path / "run_info.json").write_text("{cut")
  assert run_info.training_commits(tmp_path) == []


def test_a_fresh_run_refuses_a_workdir_with_checkpoints(dataset, whole, tmp_path):
  workdir = shutil.copytree(whole.workdir, tmp_path / "w")
  with pytest.raises(FileExistsError, match="--resume"):
    loop.train(_cfg(8), workdir, dataset, networks=tiny_networks())


def test_resume_refuses_a_checkpoint_of_another_model_config(dataset, whole, tmp_path):
  workdir = shutil.copytree(whole.workdir, tmp_path / "w")
  other = dataclasses.replace(_cfg(8), model=dataclasses.replace(config_lib.ModelConfig(), pose_scale=0.001))
  with pytest.raises(CheckpointMismatchError, match="different model config"):
    loop.train(other, workdir, dataset, resume=True, networks=tiny_networks())


class _NaNReflectance(TinyReflectance):
  def __call__(self, images, train=False):
    return super().__call__(images, train) * np.nan


def test_non_finite_loss_stops_naming_the_term_after_saving_the_last_good_state(dataset, tmp_path):
  networks = tiny_networks()._replace(reflectance=_NaNReflectance())
  cfg = _cfg(4)
  with pytest.raises(loop.NonFiniteLossError, match=r"step 1: non-finite .*pe_reflectance.*reconstruction"):
    loop.train(cfg, tmp_path / "w", dataset, networks=networks)
  _, saved = restore_for_inference(tmp_path / "w")
  initial = init_variables(networks, jax.random.split(jax.random.PRNGKey(cfg.train.seed))[0], 32, 32)
  for a, b in zip(jax.tree.leaves(saved["depth"]), jax.tree.leaves(initial["depth"]), strict=True):
    np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def test_skip_mode_counts_the_skipped_steps_and_a_run_that_skipped_most_fails(dataset, tmp_path):
  networks = tiny_networks()._replace(reflectance=_NaNReflectance())
  cfg = _cfg(6, validate=False)   # 4 steps per epoch, the rate halved each epoch
  cfg = dataclasses.replace(cfg, optim=dataclasses.replace(cfg.optim, skip_nonfinite=True, decay_every_epochs=1,
                                                           decay_factor=0.5))
  with pytest.raises(loop.NonFiniteLossError, match="6 of 6 steps were skipped as non-finite"):
    loop.train(cfg, tmp_path / "w", dataset, networks=networks)
  rows = [json.loads(line) for line in (tmp_path / "w" / "metrics.jsonl").read_text().splitlines()]
  assert [r["skipped_steps"] for r in rows if "skipped_steps" in r] == [1, 2, 3, 4, 5, 6]
  assert [r["log_window"] for r in rows] == [0] * 6   # no finite step to average: the step's own values, marked
  # no update was applied, so the schedule has not advanced: the rate logged is still the first
  assert [r["learning_rate"] for r in rows] == [pytest.approx(cfg.optim.learning_rate)] * 6
  assert (tmp_path / "w" / "checkpoints" / "6").is_dir()


def test_relative_workdir_trains_checkpoints_and_restores(dataset, tmp_path, monkeypatch):
  """orbax refuses relative paths; every path a user types is taken relative to the current directory."""
  monkeypatch.chdir(tmp_path)
  loop.train(_cfg(2), "runs/rel", dataset, networks=tiny_networks())
  assert (tmp_path / "runs" / "rel" / "checkpoints" / "2").is_dir()
  cfg, variables = restore_for_inference("runs/rel")
  assert cfg.name == "loop_test" and set(variables) == {"depth", "pose", "reflectance", "illumination"}
  resumed = loop.train(_cfg(3), "runs/rel", dataset, resume=True, networks=tiny_networks())
  assert int(resumed.state.step) == 3


def test_a_leftover_temporary_checkpoint_does_not_block_a_fresh_run(dataset, tmp_path):
  (tmp_path / "w" / "checkpoints" / "30.orbax-checkpoint-tmp").mkdir(parents=True)
  assert int(loop.train(_cfg(2), tmp_path / "w", dataset, networks=tiny_networks()).state.step) == 2


def test_ground_truth_poses_drive_the_warp_and_leave_the_pose_net_untrained(dataset, tmp_path):
  from delightmono_jax.data import build_dataset
  from delightmono_jax.train.step import model_outputs
  cfg = dataclasses.replace(_cfg(3), train=dataclasses.replace(_cfg(3).train, pose_source="ground_truth",
                                                               ground_truth_pose_scale=0.01))
  networks = tiny_networks()
  result = loop.train(cfg, tmp_path / "w", dataset, networks=networks)
  initial = init_variables(networks, jax.random.split(jax.random.PRNGKey(cfg.train.seed))[0], 32, 32)
  trained = jax.device_get(result.state.params)
  for a, b in zip(jax.tree.leaves(trained["pose"]), jax.tree.leaves(initial["pose"]["params"]), strict=True):
    np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
  assert not all(np.array_equal(np.asarray(a), np.asarray(b)) for a, b in
                 zip(jax.tree.leaves(trained["depth"]), jax.tree.leaves(initial["depth"]["params"])))
  # the transforms the losses warp with are the dataset's, translations scaled
  train_ds = build_dataset("synthetic", dataset, "train", 32, 32, frame_offsets=(0, -1, 1), poses=True)
  item = train_ds[0]
  assert "depth_gt" not in item and item["pose_gt"].shape == (3, 4, 4)
  batch = {k: jax.numpy.asarray(item[k])[None] for k in ("images", "images_aug", "K", "pose_gt", "fov_mask")}
  outputs, _ = model_outputs(networks, config_lib.resolve(cfg), initial, batch, train=False)
  for s in (1, 2):
    expected = np.linalg.inv(item["pose_gt"][s]) @ item["pose_gt"][0]
    expected[:3, 3] *= 0.01
    np.testing.assert_allclose(np.asarray(outputs["T"][s - 1, 0]), expected, atol=1e-5)


def test_ground_truth_poses_need_a_dataset_that_has_them():
  with pytest.raises(ValueError, match="only the synthetic endoscope has ground-truth poses"):
    config_lib.validate(dataclasses.replace(_cfg(2), data=dataclasses.replace(_cfg(2).data, dataset="scared"),
                                            train=dataclasses.replace(_cfg(2).train, pose_source="ground_truth")))


def test_retention_keeps_the_latest_checkpoints_and_the_one_with_the_lowest_validation_metric(tmp_path):
  checkpoints = Checkpoints(tmp_path, keep=1)
  cfg = config_lib.resolve(config_lib.Config())
  for step, metric in ((1, 0.5), (2, 0.1), (3, 0.9), (4, None)):   # lower is better; step 4 not validated
    state = TrainState(step=jnp.asarray(step, jnp.int32), params={"a": jnp.full(3, float(step))}, batch_stats={},
                       opt_state=(), rng=jnp.zeros(2, jnp.uint32))
    checkpoints.save(state, cfg, 0, best_metric=metric)
    checkpoints.wait()
  checkpoints.close()
  assert _checkpoint_steps(tmp_path) == ["2", "4"]
