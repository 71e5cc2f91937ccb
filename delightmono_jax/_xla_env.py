"""XLA flags that must be set before JAX initialises its backends.

jaxlib 0.10.2 miscompiles some batched gradients on CPU (jax-ml/jax#39103); the YNN fusion flag with an
empty value avoids it at no measurable cost. The package pins jaxlib 0.10.1, which is correct, and sets the
flag as well so that a user who upgrades jaxlib is still protected.
"""
import os

_YNN_FLAG = "--xla_cpu_experimental_ynn_fusion_type="


def configure() -> None:
  flags = os.environ.get("XLA_FLAGS", "")
  if "xla_cpu_experimental_ynn_fusion_type" not in flags:
    os.environ["XLA_FLAGS"] = (flags + " " + _YNN_FLAG).strip()
