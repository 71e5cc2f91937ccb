"""``WORKDIR/run_info.json``: what ran, so that a run explains itself without its shell history.

The package and library versions, the git commit of the code (``-dirty`` with uncommitted changes; ``unknown``
outside a checkout), the devices and processes, the command line, the host, the start time (UTC) and the step it
started from. A resumed run writes its own start and keeps the earlier ones under ``previous``.
"""
import datetime
import importlib.metadata
import json
import pathlib
import platform
import socket
import subprocess
import sys

import jax

LIBRARIES = ("jax", "jaxlib", "flax", "optax", "orbax-checkpoint", "numpy", "grain", "opencv-python-headless")
_SOURCE = pathlib.Path(__file__).resolve().parents[2]   # the checkout holding delightmono_jax/, if it is one


def code_commit(root: pathlib.Path = _SOURCE) -> str:
  def git(*args):
    try:
      done = subprocess.run(["git", *args], cwd=root, capture_output=True, text=True, timeout=10)
    except (OSError, subprocess.TimeoutExpired):
      return ""
    return done.stdout.strip() if done.returncode == 0 else ""
  commit = git("rev-parse", "HEAD")
  if not commit:
    return "unknown"
  return commit + ("-dirty" if git("status", "--porcelain", "--untracked-files=no") else "")


def _version(name: str) -> str | None:
  try:
    return importlib.metadata.version(name)
  except importlib.metadata.PackageNotFoundError:
    return None


def describe(start_step: int) -> dict:
  import delightmono_jax
  return {
      "started": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"),
      "start_step": int(start_step), "command": sys.argv, "host": socket.gethostname(),
      "package": {"delightmono_jax": delightmono_jax.__version__, "commit": code_commit()},
      "libraries": {name: _version(name) for name in LIBRARIES},
      "python": platform.python_version(), "platform": platform.platform(),
      "processes": jax.process_count(),
      "devices": [{"id": d.id, "platform": d.platform, "kind": d.device_kind, "process": d.process_index}
                  for d in jax.devices()]}


def write(workdir, start_step: int) -> dict:
  """Writes ``workdir/run_info.json`` for a run starting at ``start_step`` -> what it wrote."""
  path = pathlib.Path(workdir) / "run_info.json"
  info = describe(start_step)
  if path.is_file():
    try:
      earlier = json.loads(path.read_text())
    except ValueError:
      earlier = None   # a file cut by a crash is replaced
    if isinstance(earlier, dict):
      info["previous"] = earlier.pop("previous", []) + [earlier]
  partial = path.with_name(".run_info.json.partial")
  partial.write_text(json.dumps(info, indent=2) + "\n")
  partial.replace(path)
  return info


def training_commits(workdir) -> list[str]:
  """The code commits a run trained with, one per start (resumes included) without repeats, from its
  ``run_info.json``; [] where it has none."""
  path = pathlib.Path(workdir) / "run_info.json"
  try:
    info = json.loads(path.read_text())
  except (OSError, ValueError):
    return []
  commits = [entry.get("package", {}).get("commit") for entry in [*info.get("previous", []), info]]
  return list(dict.fromkeys(c for c in commits if c))
