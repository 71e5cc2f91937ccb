"""The depth net as a portable artefact: ``jax.export`` of the inference function, with its weights and a script
that runs them with jax and numpy alone (no delightmono_jax, no Flax).

  DIR/depth.jax       the serialised program ``f(weights, frames) -> depth``: frames [n, H, W, 3] uint8 at the
                      model's resolution (n symbolic), depth [n, H, W] float32; lowered for ``platforms``
  DIR/weights.npz     the depth net's variables as w0000, w0001, ... in the order ``f`` takes them
  DIR/metadata.json   resolution, depth range, the config, the jax version that wrote it, the platforms
  DIR/run.py          ``python DIR/run.py frames.npy depth.npy`` (a copy of :mod:`.exported_run`)

The program is the one ``predict`` and :class:`delightmono_jax.Model` run (``inference.inference_fn``), without the
frame enhancement of a ``data.enhance`` model, which the caller applies. A
serialised program stays loadable by later jax versions within jax's export compatibility window (six months).
"""
import json
import pathlib

import jax
import jax.numpy as jnp
import numpy as np
from jax import export

from delightmono_jax import config as config_lib
from delightmono_jax import models
from delightmono_jax.eval import exported_run, inference
from delightmono_jax.weights.checkpoint import check_new_directory, staged_directory

PLATFORMS = ("cpu", "cuda", "tpu")


def depth_function(cfg, variables):
  """-> (``f(weights, frames) -> depth [n, H, W]``, the weights as a flat list)."""
  networks = models.build_networks(cfg.model)
  inference.check_variables(networks, variables, cfg.data.height, cfg.data.width)
  apply = inference.inference_fn(networks, cfg.model, outputs=("depth",))
  leaves, treedef = jax.tree_util.tree_flatten(variables["depth"])

  def depth(weights, frames):
    return apply({"depth": jax.tree_util.tree_unflatten(treedef, weights)}, frames)["depth"][..., 0]

  return depth, [np.asarray(leaf) for leaf in leaves]


def export_depth(cfg, variables, out, platforms=PLATFORMS, source: str = "") -> pathlib.Path:
  """Writes the folder of the module docstring into the new directory ``out`` -> its path."""
  cfg = config_lib.resolve(cfg)
  unknown = sorted(set(platforms) - set(PLATFORMS))
  if unknown or not platforms:
    raise ValueError(f"platforms {tuple(platforms)}: expected some of {PLATFORMS}")
  out = check_new_directory(out, "--out")
  height, width = cfg.data.height, cfg.data.width
  depth, weights = depth_function(cfg, variables)
  batch = export.symbolic_shape("n")[0]
  exported = export.export(jax.jit(depth), platforms=tuple(platforms))(
      [jax.ShapeDtypeStruct(w.shape, w.dtype) for w in weights],
      jax.ShapeDtypeStruct((batch, height, width, 3), jnp.uint8))
  min_depth = cfg.model.min_depth
  metadata = {"height": height, "width": width, "input": f"uint8 [n, {height}, {width}, 3] RGB",
              "output": f"float32 depth [n, {height}, {width}], in [{min_depth}, {cfg.model.max_depth}] model units",
              "min_depth": min_depth, "max_depth": cfg.model.max_depth, "platforms": list(platforms),
              "jax_version": jax.__version__, "num_weights": len(weights), "source": source,
              "config": config_lib.to_dict(cfg)}
  with staged_directory(out) as staging:
    (staging / exported_run.PROGRAM).write_bytes(exported.serialize())
    np.savez(staging / exported_run.WEIGHTS, **{exported_run.weight_name(i): w for i, w in enumerate(weights)})
    (staging / exported_run.METADATA).write_text(json.dumps(metadata, indent=2) + "\n")
    (staging / "run.py").write_bytes(pathlib.Path(exported_run.__file__).read_bytes())
  return out
