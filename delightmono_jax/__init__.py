"""DeLightMono in JAX/Flax.

Importing the package sets the XLA flags it needs before JAX initialises (see ``_xla_env``).
"""
from delightmono_jax import _xla_env

_xla_env.configure()

__version__ = "0.1.0"
