import os
import pathlib

import delightmono_jax  # noqa: F401  (sets the XLA flags before JAX initialises)
import jax

_CACHE = pathlib.Path(__file__).resolve().parent.parent / ".cache" / "jax_compilation"
jax.config.update("jax_compilation_cache_dir", os.environ.get("JAX_COMPILATION_CACHE_DIR", str(_CACHE)))
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)
