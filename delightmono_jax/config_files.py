"""Which file ``--config`` names: a config file's path, or the name of a shipped config.

The shipped configs are the files of the repository's top-level ``configs/``, installed with the package as
``delightmono_jax.configs`` (``pyproject.toml``), so a name works from a checkout and from an installed package.
"""
import ast
import importlib.resources
import pathlib


def shipped() -> dict[str, pathlib.Path]:
  """Name -> path of every shipped config, in name order."""
  folder = pathlib.Path(str(importlib.resources.files("delightmono_jax.configs")))
  return {p.stem: p for p in sorted(folder.glob("*.py")) if not p.name.startswith("_")}


def find(name_or_path: str) -> pathlib.Path:
  """An existing file as given; else the shipped config of that name (``quickstart`` or ``quickstart.py``)."""
  path = pathlib.Path(name_or_path)
  if path.is_file():
    return path
  configs = shipped()
  if path.parent == pathlib.Path(".") and path.name.removesuffix(".py") in configs:
    return configs[path.name.removesuffix(".py")]
  raise FileNotFoundError(f"config file {name_or_path!r} does not exist, and no shipped config has that name "
                          f"(shipped: {', '.join(configs)}; `delightmono configs` describes them)")


def summary(path: pathlib.Path) -> str:
  """The first paragraph of a config file's docstring, on one line (the file is read, not run)."""
  docstring = ast.get_docstring(ast.parse(path.read_text())) or ""
  return " ".join(docstring.split("\n\n")[0].split())
