"""Multi-host: two JAX processes on localhost (2 fake CPU devices each, gloo collectives) train like one process
with 4 devices, each process feeding its half of the global batch.

Devices and ``jax.distributed`` must be set up before JAX initialises, so every run is a subprocess.
"""
import os
import pathlib
import socket
import subprocess
import sys
import time

import numpy as np
import pytest

from delightmono_jax.train import distributed

ROOT = pathlib.Path(__file__).resolve().parent.parent
TIMEOUT_S = 600

# argv: output .npz. Two train steps of the tiny networks with SGD on the global batches random_batch(seed=i);
# the process with index 0 writes initial params, final params, batch stats and the last loss.
SCRIPT = r"""
import sys
import delightmono_jax
from delightmono_jax.train.distributed import initialize_from_env
multihost = initialize_from_env()
import jax, numpy as np, optax
from flax import traverse_util
from delightmono_jax.train.sharding import make_mesh, replicated, shard_batch
from delightmono_jax.train.state import create_train_state
from delightmono_jax.train.step import make_train_step
from tests.train_fixtures import random_batch, tiny_setup

assert jax.device_count() == 4, jax.devices()
assert jax.process_count() == (2 if multihost else 1), jax.process_count()
cfg, networks, variables = tiny_setup()
tx = optax.sgd(0.1)
mesh = make_mesh()
state = jax.jit(lambda: create_train_state(variables, tx, jax.random.PRNGKey(0)), out_shardings=replicated(mesh))()
step = make_train_step(networks, cfg, tx, mesh)
per_process = cfg.train.batch_size // jax.process_count()
for i in range(2):
  full = random_batch(seed=i)
  rows = slice(jax.process_index() * per_process, (jax.process_index() + 1) * per_process)
  batch = shard_batch({k: v[rows] for k, v in full.items()}, mesh)
  # the process-local halves assemble into exactly the global batch, spread over all 4 devices
  assert batch["images"].shape == full["images"].shape and len(batch["images"].sharding.device_set) == 4
  for shard in batch["images"].addressable_shards:
    np.testing.assert_array_equal(np.asarray(shard.data), full["images"][shard.index])
  state, metrics = step(state, batch)
out = {"loss": np.asarray(metrics["loss"])}
for prefix, tree in (("initial", {g: v["params"] for g, v in variables.items()}),
                     ("params", state.params), ("batch_stats", state.batch_stats)):
  for key, value in traverse_util.flatten_dict(jax.device_get(tree), sep="/").items():
    out[f"{prefix}/{key}"] = np.asarray(value)
if jax.process_index() == 0:
  np.savez(sys.argv[1], **out)
print("OK", jax.process_index(), float(out["loss"]))
"""


def _free_port() -> int:
  with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
    s.bind(("127.0.0.1", 0))
    return s.getsockname()[1]


def _env(devices: int, **extra) -> dict:
  env = {k: v for k, v in os.environ.items() if not k.startswith(("DELIGHTMONO_", "JAX_COORDINATOR"))}
  return dict(env, XLA_FLAGS=f"--xla_force_host_platform_device_count={devices}", PYTHONPATH=str(ROOT),
              JAX_PLATFORMS="cpu", **extra)


def _launch(env: dict, out: pathlib.Path, log: pathlib.Path) -> tuple[subprocess.Popen, pathlib.Path]:
  with open(log, "w") as f:
    proc = subprocess.Popen([sys.executable, "-c", SCRIPT, str(out)], cwd=ROOT, env=env, stdout=f,
                            stderr=subprocess.STDOUT, text=True)
  return proc, log


def _wait_all(procs: dict) -> None:
  """Waits for every process under one deadline; as soon as one fails (a peer of a dead process would block in
  its collectives) or time runs out, kills the rest, then reports the failures' logs."""
  deadline = time.monotonic() + TIMEOUT_S
  try:
    while time.monotonic() < deadline:
      codes = [proc.poll() for proc, _ in procs.values()]
      if any(codes) or all(code == 0 for code in codes):
        break
      time.sleep(0.5)
  finally:
    for proc, _ in procs.values():
      if proc.poll() is None:
        proc.kill()
        proc.wait()
  failed = {name: log.read_text()[-3000:] for name, (proc, log) in procs.items() if proc.returncode}
  assert not failed, failed


def _load(path: pathlib.Path) -> dict:
  with np.load(path) as f:
    return {k: f[k] for k in f.files}


@pytest.mark.slow
def test_two_processes_match_one_process_with_four_devices(tmp_path):
  port = _free_port()
  coordinator = {distributed.COORDINATOR: f"127.0.0.1:{port}", distributed.NUM_PROCESSES: "2",
                 "JAX_COORDINATOR_BIND_ADDRESS": f"127.0.0.1:{port}"}
  procs = {f"process {i}": _launch(_env(2, **coordinator, **{distributed.PROCESS_ID: str(i)}),
                                   tmp_path / "multihost.npz", tmp_path / f"process{i}.log") for i in range(2)}
  procs["single"] = _launch(_env(4), tmp_path / "single.npz", tmp_path / "single.log")
  _wait_all(procs)
  for i in range(2):
    assert f"OK {i}" in (tmp_path / f"process{i}.log").read_text()
  multi, single = _load(tmp_path / "multihost.npz"), _load(tmp_path / "single.npz")
  assert multi.keys() == single.keys()
  # Same tolerance scheme as test_train_sharding: per group, the parameter update agrees up to float
  # reassociation relative to the update's size; statistics and loss agree closely.
  groups = {k.split("/")[1] for k in single if k.startswith("params/")}
  for group in groups:
    keys = [k for k in single if k.startswith(f"params/{group}/")]
    d1 = [single[k] - single["initial" + k[len("params"):]] for k in keys]
    d2 = [multi[k] - multi["initial" + k[len("params"):]] for k in keys]
    scale = max(float(np.abs(x).max()) for x in d1)
    error = max(float(np.abs(x - y).max()) for x, y in zip(d1, d2))
    assert scale > 0 and error <= 1e-3 * scale, (group, error, scale)
  for key in (k for k in single if k.startswith("initial/")):
    np.testing.assert_array_equal(multi[key], single[key])
  for key in (k for k in single if k.startswith("batch_stats/")):
    np.testing.assert_allclose(multi[key], single[key], rtol=1e-4, atol=1e-6, err_msg=key)
  np.testing.assert_allclose(multi["loss"], single["loss"], rtol=1e-5)


@pytest.mark.parametrize("environ, message", [
    ({distributed.COORDINATOR: "127.0.0.1:1234"}, distributed.NUM_PROCESSES),
    ({distributed.COORDINATOR: "127.0.0.1", distributed.NUM_PROCESSES: "2", distributed.PROCESS_ID: "0"},
     "host:port"),
    ({distributed.COORDINATOR: "127.0.0.1:1234", distributed.NUM_PROCESSES: "2", distributed.PROCESS_ID: "2"},
     r"\[0, "),
    ({distributed.COORDINATOR: "127.0.0.1:1234", distributed.NUM_PROCESSES: "two", distributed.PROCESS_ID: "0"},
     "integer"),
])
def test_bad_environment_is_refused(environ, message):
  with pytest.raises(ValueError, match=message):
    distributed.distributed_args(environ)


def test_environment_to_initialize_arguments():
  assert distributed.distributed_args({}) is None
  assert distributed.initialize_from_env({}) is None
  environ = {distributed.COORDINATOR: "10.0.0.1:5000", distributed.NUM_PROCESSES: "3", distributed.PROCESS_ID: "2"}
  assert distributed.distributed_args(environ) == {"coordinator_address": "10.0.0.1:5000", "num_processes": 3,
                                                   "process_id": 2}


SLURM = {"SLURM_JOB_ID": "77", "SLURM_STEP_NODELIST": "node[1-2]", "SLURM_NTASKS": "2", "SLURM_PROCID": "1",
         "SLURM_LOCALID": "0"}
OMPI = {"OMPI_MCA_orte_hnp_uri": "1.2.3.4:5", "OMPI_COMM_WORLD_SIZE": "4", "OMPI_COMM_WORLD_RANK": "0"}


@pytest.mark.parametrize("environ, expected", [
    (SLURM, "Slurm"), (OMPI, "Open MPI"),
    ({**SLURM, "SLURM_NTASKS": "1"}, None),                              # a one-task Slurm job: a single-host run
    ({k: v for k, v in SLURM.items() if k != "SLURM_STEP_NODELIST"}, None),   # what JAX detects Slurm by, incomplete
    ({**OMPI, "OMPI_COMM_WORLD_SIZE": "1"}, None), ({}, None),
])
def test_cluster_detection_and_the_fallback_to_jax_s_own(environ, expected, monkeypatch):
  calls = []
  monkeypatch.setattr(distributed.jax.distributed, "initialize", lambda **kwargs: calls.append(kwargs))
  assert distributed.detected_cluster(environ) == expected
  assert distributed.initialize_from_env(environ) == expected
  assert calls == ([{}] if expected else [])   # no arguments: JAX reads the cluster manager's variables itself
  calls.clear()   # the project's variables win over a cluster manager's
  coordinator = {distributed.COORDINATOR: "10.0.0.1:5000", distributed.NUM_PROCESSES: "2", distributed.PROCESS_ID: "0"}
  assert distributed.initialize_from_env({**environ, **coordinator}) == distributed.COORDINATOR
  assert calls == [{"coordinator_address": "10.0.0.1:5000", "num_processes": 2, "process_id": 0}]
