"""The file ``delightmono train-enhancer`` writes: the SCI illumination estimator's variables, flattened into an
``.npz`` (``params/...``, ``batch_stats/...``) with a ``meta`` JSON entry; read without pickle."""
import json
import os
import pathlib

import numpy as np
from flax import traverse_util

FORMAT = "delightmono-enhancer-v1"


def save(path, variables: dict, meta: dict) -> None:
  """Writes ``variables`` ({"params", "batch_stats"} of ``models.sci.IlluminationEstimator``) whole or not at all."""
  file = pathlib.Path(path)
  if file.suffix != ".npz":
    raise ValueError(f"enhancer file {str(file)!r}: expected a .npz path")
  arrays = {k: np.asarray(v) for k, v in traverse_util.flatten_dict(variables, sep="/").items()}
  arrays["meta"] = np.array(json.dumps({"format": FORMAT, **meta}))
  partial = file.with_name(file.name + ".partial.npz")
  np.savez(partial, **arrays)
  os.replace(partial, file)


def load(path) -> tuple[dict, dict]:
  """-> (the estimator's variables, the meta dict); a clear error for a missing, unreadable or foreign file."""
  file = pathlib.Path(path).expanduser()
  if not file.is_file():
    raise FileNotFoundError(f"enhancer file {str(file)!r} does not exist (write one with `delightmono "
                            "train-enhancer --method sci`)")
  try:
    with np.load(file, allow_pickle=False) as data:
      arrays = {k: data[k] for k in data.files}
  except Exception as e:  # numpy raises many types for a damaged file
    raise ValueError(f"enhancer file {str(file)!r} is not a readable .npz file ({e})") from e
  try:
    meta = json.loads(str(arrays.pop("meta")))
  except (KeyError, ValueError):
    meta = {}
  if meta.get("format") != FORMAT:
    raise ValueError(f"enhancer file {str(file)!r} was not written by `delightmono train-enhancer` (format "
                     f"{meta.get('format')!r}, expected {FORMAT!r})")
  return traverse_util.unflatten_dict(arrays, sep="/"), meta
