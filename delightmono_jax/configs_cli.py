"""`delightmono configs`: the shipped configs, one line each (use one with ``--config NAME``)."""
import argparse

from delightmono_jax import config_files


def add_arguments(parser: argparse.ArgumentParser) -> None:
  """The command has no options."""


def run(args) -> int:
  configs = config_files.shipped()
  width = max(map(len, configs))
  for name, path in configs.items():
    print(f"{name:<{width}}  {config_files.summary(path)}")
  return 0
