"""What an installed package holds: every subpackage, the shipped configs (``--config NAME`` outside a checkout),
the licence; and every third-party module the package imports is a declared dependency."""
import ast
import os
import pathlib
import shutil
import subprocess
import sys
import tomllib
import zipfile

import pytest
import setuptools

ROOT = pathlib.Path(__file__).resolve().parent.parent
PYPROJECT = tomllib.loads((ROOT / "pyproject.toml").read_text())
# import name -> distribution name, where they differ
DISTRIBUTIONS = {"cv2": "opencv-python-headless", "orbax": "orbax-checkpoint", "tensorboardX": "tensorboardx"}
# imported only where needed, saying which extra to install when missing: torch (.pth files), matplotlib (plot)
OPTIONAL = {"torch", "matplotlib"}


def test_the_package_list_holds_every_subpackage():
  found = set(setuptools.find_packages(str(ROOT), include=["delightmono_jax*"]))
  listed = set(PYPROJECT["tool"]["setuptools"]["packages"])
  assert listed == found | {"delightmono_jax.configs"}


def _imported_modules():
  modules = set()
  for root in ("delightmono_jax", "configs"):
    for file in (ROOT / root).rglob("*.py"):
      for node in ast.walk(ast.parse(file.read_text())):
        if isinstance(node, ast.Import):
          modules |= {alias.name.split(".")[0] for alias in node.names}
        elif isinstance(node, ast.ImportFrom) and node.level == 0:
          modules.add(node.module.split(".")[0])
  return modules - set(sys.stdlib_module_names) - {"delightmono_jax"}


def _names(requirements):
  return {requirement.split(";")[0].split("[")[0].split("=")[0].split(">")[0].split("<")[0].strip().lower()
          for requirement in requirements}


def test_every_imported_module_is_a_declared_dependency():
  declared = _names(PYPROJECT["project"]["dependencies"])
  extras = _names(PYPROJECT["project"]["optional-dependencies"]["torch"] +
                  PYPROJECT["project"]["optional-dependencies"]["plot"])
  for module in _imported_modules():
    name = DISTRIBUTIONS.get(module, module).lower()
    assert name in (extras if module in OPTIONAL else declared), module


@pytest.fixture(scope="module")
def installed(tmp_path_factory):
  """The package as a wheel built from a copy of this tree installs it (without its dependencies, which this venv
  has); the copy keeps setuptools' build folder out of the checkout."""
  tmp = tmp_path_factory.mktemp("wheel")
  for name in ("pyproject.toml", "README.md", "LICENSE"):
    shutil.copy(ROOT / name, tmp / name)
  for name in ("delightmono_jax", "configs"):
    shutil.copytree(ROOT / name, tmp / name, ignore=shutil.ignore_patterns("__pycache__"))
  subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "-q", "-w", str(tmp / "dist"), str(tmp)],
                 check=True, capture_output=True, timeout=300)
  wheel = next((tmp / "dist").glob("delightmono_jax-*.whl"))
  with zipfile.ZipFile(wheel) as archive:
    archive.extractall(tmp / "site")
  return tmp / "site"


def test_the_wheel_ships_every_config_and_the_licence(installed):
  shipped = sorted(p.name for p in (installed / "delightmono_jax" / "configs").glob("*.py"))
  assert shipped == sorted(p.name for p in (ROOT / "configs").glob("*.py"))
  licence = next(installed.glob("delightmono_jax-*.dist-info/licenses/LICENSE")).read_text()
  assert "Apache License" in licence and "Version 2.0, January 2004" in licence


def test_the_wheel_ships_the_type_marker_and_the_exported_models_script(installed):
  assert (installed / "delightmono_jax" / "py.typed").is_file()
  assert (installed / "delightmono_jax" / "eval" / "exported_run.py").is_file()


def test_the_cuda12_extra_is_jax_s_own_at_the_pinned_version():
  """The README's GPU line: `.[cuda12]` asks for jax[cuda12] at the pinned jax, and that jax release's extra
  brings the CUDA 12 plugin of the same version (what `pip install --dry-run -e ".[cuda12]"` resolved to, in
  benchmarks/RESULTS.md)."""
  import importlib.metadata
  pinned = next(r for r in PYPROJECT["project"]["dependencies"] if r.startswith("jax=="))
  assert PYPROJECT["project"]["optional-dependencies"]["cuda12"] == [pinned.replace("jax==", "jax[cuda12]==")]
  version = pinned.split("==")[1]
  assert importlib.metadata.version("jax") == version
  requires = importlib.metadata.metadata("jax").get_all("Requires-Dist")
  plugin = [r for r in requires if r.startswith("jax-cuda12-plugin") and 'extra == "cuda12"' in r]
  assert plugin and f">={version}" in plugin[0] and f"<={version}" in plugin[0], plugin


def test_a_config_name_works_from_the_installed_package(installed, tmp_path):
  script = ("from delightmono_jax import config, config_files; import delightmono_jax\n"
            "print(delightmono_jax.__file__); print(config_files.find('quickstart'))\n"
            "print(config.load_config('quickstart', ['train.max_steps=2']).train.max_steps)")
  env = {**os.environ, "PYTHONPATH": str(installed)}
  run = subprocess.run([sys.executable, "-c", script], cwd=tmp_path, env=env, capture_output=True, text=True,
                       timeout=120)
  assert run.returncode == 0, run.stderr
  package, quickstart, steps = run.stdout.split()
  assert pathlib.Path(package).is_relative_to(installed) and pathlib.Path(quickstart).is_relative_to(installed)
  assert steps == "2"
