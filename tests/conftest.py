import os
import pathlib
import signal

import pytest

# The tests' programs compile with LLVM's optimisation off: XLA:CPU then compiles a tiny train step in 60 % of the
# time (14.5 s against 23.3 s here), which is most of what the suite does. The programs are the same; their results
# differ by float32 rounding (that step's first loss: 2.2523861 at XLA's default, 2.2523854 here). Outside the tests
# the package keeps XLA's default. Subprocesses inherit the flag through XLA_FLAGS.
if "xla_backend_optimization_level" not in os.environ.get("XLA_FLAGS", ""):
  os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") + " --xla_backend_optimization_level=0").strip()

import delightmono_jax  # noqa: E402,F401  (adds the package's XLA flags before JAX initialises)
import jax  # noqa: E402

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
