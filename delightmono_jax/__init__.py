"""DeLightMono in JAX/Flax.

The public Python API (loaded on first use, so that ``import delightmono_jax`` stays light):

  model = delightmono_jax.load_model("runs/quickstart")    # a training workdir or checkpoint directory
  maps = model.predict(frames, outputs=("depth", "reflectance", "illumination"))
  result = delightmono_jax.evaluate_depth(gt_depths, list(maps["disp"]), delightmono_jax.protocol_for("scared"))

Importing the package sets the XLA flags it needs before JAX initialises (see ``_xla_env``).
"""
import importlib
from typing import TYPE_CHECKING

from delightmono_jax import _xla_env

_xla_env.configure()

__version__ = "0.1.0"

_PUBLIC = {
    "Model": "delightmono_jax.api", "load_model": "delightmono_jax.api",
    "evaluate_depth": "delightmono_jax.eval.depth_eval", "DepthResult": "delightmono_jax.eval.depth_eval",
    "Protocol": "delightmono_jax.eval.protocols", "protocol_for": "delightmono_jax.eval.protocols",
    "Config": "delightmono_jax.config",
}
__all__ = sorted(_PUBLIC) + ["__version__"]

if TYPE_CHECKING:
  from delightmono_jax.api import Model, load_model
  from delightmono_jax.config import Config
  from delightmono_jax.eval.depth_eval import DepthResult, evaluate_depth
  from delightmono_jax.eval.protocols import Protocol, protocol_for


def __getattr__(name: str):
  if name in _PUBLIC:
    return getattr(importlib.import_module(_PUBLIC[name]), name)
  raise AttributeError(f"module 'delightmono_jax' has no attribute {name!r}")
