"""XLA flags that must be set before JAX initialises its backends.

XLA:CPU's YNN fusion flag with an empty value (``YNN_FLAG``) keeps convolutions out of YNNPACK fusions. On jaxlib
0.10.2 it avoids a miscompile of batched gradients (jax-ml/jax#39103); on the pinned 0.10.1, which is correct, it
is the fast setting (without it the convolutions go to YNNPACK, 3.5x slower on a 64-channel layer; measurements in
benchmarks/RESULTS.md). It is set only on the jaxlib releases where both are measured or expected and that know
the flag (``RELEASES``: 0.10.1 up to, not including, 0.11); on any other jaxlib it is not, since XLA aborts on a flag
it does not know. A value the user set in XLA_FLAGS is left as it is.
"""
import importlib.metadata
import os
import re

YNN_FLAG = "--xla_cpu_experimental_ynn_fusion_type="
RELEASES = ((0, 10, 1), (0, 11, 0))   # [first, end) of the jaxlib releases that get the flag


def release(version: str | None) -> tuple[int, ...] | None:
  """"0.10.2", "0.10.2.dev20260101", "0.10.2rc1" -> (0, 10, 2); None for None or an unparsable string."""
  match = re.match(r"(\d+)\.(\d+)(?:\.(\d+))?", version or "")
  return tuple(int(part or 0) for part in match.groups()) if match else None


def needs_ynn_flag(jaxlib_version: str | None) -> bool:
  """Whether the installed jaxlib (its version string; None: not installed) needs the flag (module docstring)."""
  parsed = release(jaxlib_version)
  return parsed is not None and RELEASES[0] <= parsed < RELEASES[1]


def installed_jaxlib() -> str | None:
  try:
    return importlib.metadata.version("jaxlib")
  except importlib.metadata.PackageNotFoundError:
    return None


def configure(environ=None, jaxlib_version: str | None = None) -> None:
  """Adds the flag to ``environ["XLA_FLAGS"]`` (default ``os.environ``) where the jaxlib (default: the installed
  one) needs it and the user has not set it."""
  environ = os.environ if environ is None else environ
  flags = environ.get("XLA_FLAGS", "")
  if "xla_cpu_experimental_ynn_fusion_type" in flags:
    return
  if needs_ynn_flag(installed_jaxlib() if jaxlib_version is None else jaxlib_version):
    environ["XLA_FLAGS"] = (flags + " " + YNN_FLAG).strip()
