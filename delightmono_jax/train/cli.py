"""`delightmono train --config NAME|FILE [--data DIR] [--workdir DIR] [--resume] [key=value ...]`."""
import argparse
import pathlib

from delightmono_jax import config as config_lib


def add_arguments(parser: argparse.ArgumentParser) -> None:
  parser.add_argument("--config", required=True, help="a shipped config by name (`delightmono configs` lists them) "
                                                       "or a config file (defines get_config())")
  parser.add_argument("--data", help="dataset root (default: data.path, else the built-in synthetic data, "
                                     "rendered once into ~/.cache/delightmono)")
  parser.add_argument("--workdir", help="where checkpoints, metrics and events go (default: runs/<config name>)")
  parser.add_argument("--resume", action="store_true", help="continue exactly from the newest intact checkpoint "
                                                            "in --workdir")
  parser.add_argument("--allow-config-change", action="store_true",
                      help="with --resume: continue even though the data or training settings differ from the "
                           "run's config.json (the change is printed and recorded)")
  parser.add_argument("overrides", nargs="*", metavar="key=value",
                      help="config overrides, e.g. train.max_steps=100 loss.beta=0.3 data.height=128")


def run(args) -> int:
  from delightmono_jax.train.distributed import initialize_from_env
  initialize_from_env()  # multi-host: DELIGHTMONO_COORDINATOR / _NUM_PROCESSES / _PROCESS_ID (README)
  from delightmono_jax.train import loop
  cfg = config_lib.load_config(args.config, args.overrides)
  workdir = pathlib.Path(args.workdir or pathlib.Path("runs") / cfg.name)
  result = loop.train(cfg, workdir, data_path=args.data, resume=args.resume,
                      allow_config_change=args.allow_config_change)
  skipped = f" ({result.skipped_steps} skipped as non-finite)" if result.skipped_steps else ""
  print(f"\ntrained {cfg.name} to step {int(result.state.step)}{skipped} in {workdir}")
  if result.validation:
    last = result.validation[-1]
    print("last validation: " + ", ".join(f"{k[4:]}={v:.4f}" for k, v in last.items() if k.startswith("val/")))
  if cfg.train.evaluate_test:
    from delightmono_jax.train.final_eval import evaluate_test_split
    evaluate_test_split(result, args.data)
  return 0
