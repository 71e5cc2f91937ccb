"""jaxlib 0.10.2 miscompiled batched gradients of conv nets on CPU (rows of jit(jacrev(f)) came out identical;
jax-ml/jax#39103). This guards the pinned version / XLA flag: jit and eager must agree; and the decision where the
package sets the flag."""
import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from delightmono_jax import _xla_env


def _conv_net(w, x):
  y = jax.lax.conv_general_dilated(x, w, (1, 1), "SAME", dimension_numbers=("NHWC", "HWIO", "NHWC"))
  return jnp.tanh(y).mean(axis=(1, 2)).reshape(-1)


def test_jit_jacrev_and_vmapped_vjp_match_eager():
  w = jax.random.normal(jax.random.PRNGKey(0), (3, 3, 3, 4)) * 0.3
  x = jax.random.normal(jax.random.PRNGKey(1), (2, 8, 8, 3))
  eager = jax.jacrev(_conv_net)(w, x)
  jitted = jax.jit(jax.jacrev(_conv_net))(w, x)
  np.testing.assert_allclose(np.asarray(jitted), np.asarray(eager), rtol=1e-4, atol=1e-6)
  assert not np.allclose(np.asarray(jitted[0]), np.asarray(jitted[1]))  # rows really differ

  out, vjp_fn = jax.vjp(lambda w_: _conv_net(w_, x), w)
  basis = jnp.eye(out.shape[0])
  rows = jax.jit(jax.vmap(lambda e: vjp_fn(e)[0]))(basis)
  np.testing.assert_allclose(np.asarray(rows), np.asarray(eager), rtol=1e-4, atol=1e-6)


@pytest.mark.parametrize("version, expected", [
    ("0.10.1", True), ("0.10.2", True), ("0.10.2.dev20260301", True), ("0.10.3rc1", True),
    ("0.10.0", False), ("0.4.38", False), ("0.11.0", False), ("1.0", False), (None, False), ("unknown", False),
])
def test_the_ynn_flag_is_set_only_on_jaxlib_releases_that_know_it(version, expected):
  assert _xla_env.needs_ynn_flag(version) is expected
  if version:   # (None: configure would read the installed jaxlib, tested below)
    environ = {"XLA_FLAGS": "--xla_force_host_platform_device_count=4"}
    _xla_env.configure(environ, jaxlib_version=version)
    assert (_xla_env.YNN_FLAG in environ["XLA_FLAGS"]) is expected
    assert environ["XLA_FLAGS"].startswith("--xla_force_host_platform_device_count=4")   # the user's flags kept
  user = {"XLA_FLAGS": "--xla_cpu_experimental_ynn_fusion_type=individual_convolution"}
  _xla_env.configure(user, jaxlib_version="0.10.2")
  assert user["XLA_FLAGS"] == "--xla_cpu_experimental_ynn_fusion_type=individual_convolution"   # the user's choice


def test_the_installed_jaxlib_got_the_flag_it_needs():
  assert _xla_env.needs_ynn_flag(_xla_env.installed_jaxlib()) == (_xla_env.YNN_FLAG in os.environ.get("XLA_FLAGS", ""))
