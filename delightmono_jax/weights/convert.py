"""Generic conversion between torch-named numpy state dicts and Flax variables.

A Flax module whose params hold ``scale`` is a BatchNorm (torch ``weight``/``bias``/``running_mean``/
``running_var``/``num_batches_tracked``); one holding ``kernel`` is a conv (torch OIHW <-> Flax HWIO) or a
dense layer (torch [out,in] <-> Flax [in,out]), with an optional ``bias``. ``torch_name`` maps a Flax module
path (a tuple of names) to the torch prefix of its tensors.
"""
from typing import Callable, Mapping

import numpy as np

TorchName = Callable[[tuple[str, ...]], str]
TO_FLAX = {4: (2, 3, 1, 0), 2: (1, 0)}   # torch axis order -> Flax, by kernel rank
TO_TORCH = {4: (3, 2, 0, 1), 2: (1, 0)}
_BATCH_NORM = (("weight", "params", "scale"), ("bias", "params", "bias"),
               ("running_mean", "batch_stats", "mean"), ("running_var", "batch_stats", "var"))
_LIST_LIMIT = 12


def _modules(tree, path=()):
  """Yields (path, {leaf name: leaf}) for every module of a params tree (a dict holding non-dict leaves)."""
  leaves = {k: v for k, v in tree.items() if not isinstance(v, Mapping)}
  if leaves:
    yield path, leaves
  for name, child in tree.items():
    if isinstance(child, Mapping):
      yield from _modules(child, path + (name,))


def _plan(params, torch_name: TorchName):
  """-> (rows, optional keys); a row: (torch key, collection, Flax leaf path, axis order to Flax or None)."""
  rows, optional = [], set()
  for path, leaves in _modules(params):
    prefix = torch_name(path)
    if "scale" in leaves:
      rows += [(f"{prefix}.{t}", col, path + (f,), None) for t, col, f in _BATCH_NORM]
      optional.add(f"{prefix}.num_batches_tracked")
      continue
    rank = len(leaves["kernel"].shape)
    rows.append((f"{prefix}.weight", "params", path + ("kernel",), TO_FLAX[rank]))
    if "bias" in leaves:
      rows.append((f"{prefix}.bias", "params", path + ("bias",), None))
  return rows, optional


def _get(tree, path):
  for name in path:
    tree = tree[name]
  return tree


def set_path(tree, path, value):
  for name in path[:-1]:
    tree = tree.setdefault(name, {})
  tree[path[-1]] = value


def listed(keys) -> str:
  """Up to 12 sorted keys, comma-separated, and how many more."""
  keys = sorted(keys)
  more = f" ... and {len(keys) - _LIST_LIMIT} more" if len(keys) > _LIST_LIMIT else ""
  return ", ".join(keys[:_LIST_LIMIT]) + more


def from_torch(state_dict: Mapping[str, np.ndarray], template: Mapping, torch_name: TorchName, what: str,
               ignore: Callable[[str], bool] = lambda key: False) -> dict:
  """torch-named arrays -> ``{'params': ..., 'batch_stats': ...}`` shaped like ``template`` (a Flax variables
  tree of arrays or ShapeDtypeStructs; ``'batch_stats'`` only if the template has BatchNorm).

  Raises ValueError naming ``what``, every missing and unexpected key, and every shape mismatch (in torch
  layout). Keys for which ``ignore(key)`` is true (e.g. torchvision's ``fc.*``) are skipped.
  """
  rows, optional = _plan(template["params"], torch_name)
  expected = {row[0] for row in rows}
  missing = expected - set(state_dict)
  unexpected = {k for k in state_dict if k not in expected and k not in optional and not ignore(k)}
  mismatched = []
  for key, col, path, order in rows:
    if key in state_dict:
      shape = tuple(_get(template[col], path).shape)
      want = tuple(shape[i] for i in TO_TORCH[len(shape)]) if order else shape
      got = tuple(np.shape(state_dict[key]))
      if got != want:
        mismatched.append(f"{key} got {got} expected {want}")
  problems = []
  if missing:
    problems.append(f"missing keys: {listed(missing)}")
  if unexpected:
    problems.append(f"unexpected keys: {listed(unexpected)}")
  if mismatched:
    problems.append(f"shape mismatch: {'; '.join(mismatched)}")
  if problems:
    raise ValueError(f"{what}: the state dict does not fit ({len(state_dict)} keys given). " + " | ".join(problems))
  variables = {}
  for key, col, path, order in rows:
    value = np.asarray(state_dict[key], dtype=np.float32)
    set_path(variables, (col,) + path, np.ascontiguousarray(value.transpose(order)) if order else value)
  return variables


def to_torch(variables: Mapping, torch_name: TorchName) -> dict[str, np.ndarray]:
  """Flax ``{'params', ['batch_stats']}`` -> torch-named float32 arrays (inverse of ``from_torch``; BatchNorm
  also gets ``num_batches_tracked`` = 0, so that torch's strict ``load_state_dict`` accepts the result)."""
  rows, optional = _plan(variables["params"], torch_name)
  state_dict = {}
  for key, col, path, order in rows:
    value = np.asarray(_get(variables[col], path), dtype=np.float32)
    state_dict[key] = np.ascontiguousarray(value.transpose(TO_TORCH[value.ndim])) if order else value
  for key in optional:
    state_dict[key] = np.zeros((), np.int64)
  return state_dict
