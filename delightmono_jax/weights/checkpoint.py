"""Orbax checkpoints of (possibly partial) dicts of variable groups, e.g. ``{'depth': ..., 'pose': ...}``."""
import contextlib
import pathlib
import shutil

import jax
import numpy as np
import orbax.checkpoint as ocp

from delightmono_jax.errors import first_line


def check_new_directory(directory, what: str = "checkpoint directory") -> pathlib.Path:
  """-> the absolute path; raises ValueError naming ``what`` if something is already there (checkpoints and
  exports are never overwritten)."""
  path = pathlib.Path(directory).resolve()
  if path.exists():
    raise ValueError(f"{what} {str(path)!r} already exists; give a new path")
  return path


@contextlib.contextmanager
def staged_directory(path: pathlib.Path):
  """Yields the sibling ``PATH.partial`` to write into, renamed to ``path`` when the block ends and removed when it
  fails: the folder appears whole or not at all."""
  staging = path.with_name(path.name + ".partial")
  shutil.rmtree(staging, ignore_errors=True)
  staging.mkdir(parents=True)
  try:
    yield staging
  except BaseException:
    shutil.rmtree(staging, ignore_errors=True)
    raise
  staging.rename(path)


def save_variables(directory, groups: dict) -> None:
  """Writes ``groups`` (nested dicts of arrays) to a new orbax checkpoint at ``directory``."""
  path = check_new_directory(directory)
  checkpointer = ocp.StandardCheckpointer()
  checkpointer.save(path, jax.tree.map(np.asarray, groups))
  checkpointer.wait_until_finished()


def load_variables(directory) -> dict:
  """-> the saved groups as nested dicts of numpy arrays."""
  path = pathlib.Path(directory).resolve()
  if not path.is_dir():
    raise FileNotFoundError(f"checkpoint directory {str(path)!r} does not exist")
  try:
    return jax.tree.map(np.asarray, ocp.StandardCheckpointer().restore(path))
  except Exception as e:  # whatever orbax raises for a folder that is not one of its checkpoints, or a damaged one
    raise ValueError(f"{str(path)!r} is not a readable `delightmono import-weights` checkpoint "
                     f"({first_line(e)})") from e
