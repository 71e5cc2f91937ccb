import os
import pathlib
import signal

import delightmono_jax  # noqa: F401  (sets the XLA flags before JAX initialises)
import jax
import pytest

_CACHE = pathlib.Path(__file__).resolve().parent.parent / ".cache" / "jax_compilation"
jax.config.update("jax_compilation_cache_dir", os.environ.get("JAX_COMPILATION_CACHE_DIR", str(_CACHE)))
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)
# XLA:CPU takes minutes to compile threefry for the initialisers of the real networks, and rbg takes seconds
# (docs/library_facts.md). The tests need random weights, not threefry's in particular, so they draw them with
# rbg. The package keeps JAX's default, so a seed still gives users the weights it always gave.
jax.config.update("jax_default_prng_impl", "rbg")


@pytest.fixture
def python_signal_handlers():
  """Python's own SIGINT and SIGTERM handlers, whatever started the tests (a background job ignores SIGINT)."""
  before = {s: signal.signal(s, h) for s, h in ((signal.SIGINT, signal.default_int_handler),
                                                (signal.SIGTERM, signal.SIG_DFL))}
  yield
  for s, h in before.items():
    signal.signal(s, h)
