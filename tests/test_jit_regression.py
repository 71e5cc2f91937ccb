"""jaxlib 0.10.2 miscompiled batched gradients of conv nets on CPU (rows of jit(jacrev(f)) came out identical;
jax-ml/jax#39103). This guards the pinned version / XLA flag: jit and eager must agree."""
import jax
import jax.numpy as jnp
import numpy as np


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
