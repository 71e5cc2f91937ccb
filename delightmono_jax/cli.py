"""`delightmono <command>`: one entry point, subcommands implemented in the modules that own them.

Each subcommand module defines ``add_arguments(parser)`` and ``run(args) -> int``; modules are imported only
when their command runs, so ``delightmono --help`` stays fast. A user's mistake (``ValueError``, which
``errors.UserError`` is, an ``OSError`` such as a missing or unwritable file, or ``errors.TrainingFailed``) ends the
command with one line ``delightmono COMMAND: error: MESSAGE`` and exit code 2; anything else is a bug and keeps its
traceback, as every error does with ``--debug``. Ctrl-C (and a training run's SIGTERM) ends it with exit code 128 +
the signal's number.
"""
import argparse
import importlib
import signal
import sys

import delightmono_jax
from delightmono_jax.errors import TrainingFailed

USER_ERRORS = (ValueError, OSError, TrainingFailed)

COMMANDS = {
    "synth": ("delightmono_jax.data.synthetic.cli", "render the built-in synthetic endoscope dataset"),
    "prepare": ("delightmono_jax.data.prepare_cli", "convert SCARED, Hamlyn or a video into the project's layout"),
    "import-weights": ("delightmono_jax.weights.cli", "convert torchvision / Monodepth2 weights to a checkpoint"),
    "configs": ("delightmono_jax.configs_cli", "list the shipped configs (use one with --config NAME)"),
    "train": ("delightmono_jax.train.cli", "train a config (DeLightMono, the baseline or an ablation)"),
    "train-enhancer": ("delightmono_jax.train.enhancer_cli", "train SCI's enhancement network (data.enhance=sci)"),
    "evaluate": ("delightmono_jax.eval.evaluate_cli",
                 "score a checkpoint, or saved predictions, on a split under a protocol"),
    "predict": ("delightmono_jax.eval.predict_cli",
                "run a checkpoint over frames or a video; depth, maps, point clouds"),
    "plot": ("delightmono_jax.train.plot_cli", "PNGs of a run's losses and validation metrics over steps"),
    "export": ("delightmono_jax.eval.export_cli", "a checkpoint as a jax.export program or Monodepth2 .pth files"),
}


def _parser() -> argparse.ArgumentParser:
  parser = argparse.ArgumentParser(
      prog="delightmono",
      description="DeLightMono-JAX: self-supervised endoscopic depth with illumination decoupling.")
  parser.add_argument("--version", action="version", version=f"%(prog)s {delightmono_jax.__version__}")
  parser.add_argument("--debug", action="store_true", help="print the traceback of every error")
  sub = parser.add_subparsers(dest="command", metavar="COMMAND")
  for name, (module, help_text) in COMMANDS.items():
    sub.add_parser(name, help=help_text, add_help=False)
  return parser


def _enable_compilation_cache() -> None:
  """XLA's persistent compilation cache (under the project cache) unless the user chose one.

  jaxlib 0.10 logs an ERROR line per cache hit on CPU about tuning flags (``+prefer-no-gather``) it wrongly takes
  for missing machine features; C++ logging below FATAL is silenced unless the user set TF_CPP_MIN_LOG_LEVEL.
  Errors that matter still reach Python as exceptions.
  """
  import os
  os.environ.setdefault("TF_CPP_MIN_LOG_LEVEL", "3")
  import jax
  if not jax.config.jax_compilation_cache_dir:
    from delightmono_jax.train.data_setup import cache_dir
    jax.config.update("jax_compilation_cache_dir", os.environ.get("JAX_COMPILATION_CACHE_DIR",
                                                                  str(cache_dir() / "jax_compilation")))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 1.0)


def one_line(error: BaseException) -> str:
  return " ".join(str(error).split()) or type(error).__name__


def main(argv=None) -> int:
  argv = list(sys.argv[1:] if argv is None else argv)
  debug = "--debug" in argv[:1]
  argv = argv[debug:]
  if argv and argv[0] in COMMANDS:
    name = argv[0]
    _enable_compilation_cache()
    module = importlib.import_module(COMMANDS[name][0])
    parser = argparse.ArgumentParser(prog=f"delightmono {name}", description=COMMANDS[name][1])
    module.add_arguments(parser)
    args = parser.parse_args(argv[1:])
    try:
      return module.run(args) or 0
    except KeyboardInterrupt as stopped:   # what was saved, the loop has said
      if debug:
        raise
      print(f"delightmono {name}: {str(stopped) or 'interrupted'}", file=sys.stderr)
      return 128 + getattr(stopped, "signum", signal.SIGINT)
    except USER_ERRORS as error:
      if debug:
        raise
      print(f"delightmono {name}: error: {one_line(error)}", file=sys.stderr)
      return 2
  parser = _parser()
  args = parser.parse_args(argv)
  parser.print_help()
  return 0 if args.command is None else 2


if __name__ == "__main__":
  sys.exit(main())
