"""Data parallelism: one step on 4 (fake CPU) devices gives the same parameters as on 1.

Fake devices must be configured before JAX initialises, so the comparison runs in a subprocess.
"""
import os
import pathlib
import subprocess
import sys

SCRIPT = r"""
import delightmono_jax, jax, numpy as np, optax
assert jax.device_count() == 4, jax.devices()
from delightmono_jax.train.sharding import make_mesh, replicated, shard_batch
from delightmono_jax.train.state import create_train_state
from delightmono_jax.train.step import make_train_step
from tests.train_fixtures import random_batch, tiny_setup

cfg, networks, variables = tiny_setup()
# SGD, not Adam: Adam's update is ~lr * sign(g), which float reassociation can flip where g is ~0, whereas the
# SGD update is proportional to the gradient the two meshes must agree on.
tx = optax.sgd(0.1)
results = {}
for n in (1, 4):
  mesh = make_mesh(jax.devices()[:n])
  # placed as the step returns it (the loop does the same), so that the second step does not compile again
  state = jax.device_put(create_train_state(jax.tree.map(np.array, variables), tx, jax.random.PRNGKey(0)),
                         replicated(mesh))
  step = make_train_step(networks, cfg, tx, mesh)
  for i in range(2):
    batch = shard_batch(random_batch(seed=i), mesh)
    assert len(batch["images"].sharding.device_set) == n
    state, metrics = step(state, batch)
  results[n] = (jax.device_get(state.params), jax.device_get(state.batch_stats), float(metrics["loss"]))
(p1, s1, l1), (p4, s4, l4) = results[1], results[4]
initial = {g: v["params"] for g, v in variables.items()}
# Per group, the update on 4 devices equals the update on 1 up to float reassociation, measured against the size
# of the update (parameters whose gradient is analytically zero, like conv biases before BatchNorm, carry only
# rounding noise of either sign).
for group in initial:
  d1 = [np.asarray(a) - np.asarray(c) for a, c in zip(jax.tree.leaves(p1[group]), jax.tree.leaves(initial[group]))]
  d4 = [np.asarray(a) - np.asarray(c) for a, c in zip(jax.tree.leaves(p4[group]), jax.tree.leaves(initial[group]))]
  scale = max(float(np.abs(x).max()) for x in d1)
  error = max(float(np.abs(x - y).max()) for x, y in zip(d1, d4))
  assert scale > 0 and error <= 1e-3 * scale, (group, error, scale)
for group in s1:
  for a, b in zip(jax.tree.leaves(s1[group]), jax.tree.leaves(s4[group])):
    np.testing.assert_allclose(a, b, rtol=1e-4, atol=1e-6)
np.testing.assert_allclose(l1, l4, rtol=1e-5)
print("OK", l1, l4)
"""


def test_four_devices_match_one_device():
  root = pathlib.Path(__file__).resolve().parent.parent
  env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=4", PYTHONPATH=str(root),
             JAX_COMPILATION_CACHE_DIR=str(root / ".cache" / "jax_compilation"))
  proc = subprocess.run([sys.executable, "-c", SCRIPT], cwd=root, env=env, capture_output=True, text=True,
                        timeout=900)
  assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-4000:]
  assert "OK" in proc.stdout
