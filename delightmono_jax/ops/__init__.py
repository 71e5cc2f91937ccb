"""Pure, jit-able functions of the method: geometry, sampling, losses, the IRD model, metrics."""
from delightmono_jax.ops import geometry, illumination, losses, metrics, sampling

__all__ = ["geometry", "illumination", "losses", "metrics", "sampling"]
