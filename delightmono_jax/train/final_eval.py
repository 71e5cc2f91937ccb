"""The end of a training run: the test split scored under the config's protocol, printed and saved."""
import argparse

from delightmono_jax.eval import evaluate_cli
from delightmono_jax.eval.inference import make_predictor
from delightmono_jax.train import data_setup
from delightmono_jax.train.state import merge_variables


def evaluate_test_split(result, data_arg: str | None = None) -> dict | None:
  """Evaluates ``result.state`` on the test split (if the dataset has one); writes ``workdir/eval/test.{json,csv}``."""
  cfg = result.cfg
  path = data_setup.resolve_data_path(cfg, data_arg)
  if cfg.data.dataset not in evaluate_cli.DEFAULT_PROTOCOL or not data_setup.split_exists(path, "test"):
    print(f"no test split with ground truth in {path}: skipping the test evaluation")
    return None
  (result.workdir / "eval").mkdir(exist_ok=True)
  args = argparse.Namespace(checkpoint=str(result.workdir), data=path, split="test", dataset=cfg.data.dataset,
                            protocol=cfg.data.protocol, scaling=None, scale_scope=None,
                            batch_size=cfg.train.batch_size, out=str(result.workdir / "eval" / "test"))
  predictor = make_predictor(cfg, merge_variables(result.state.params, result.state.batch_stats), "train state")
  print(f"test split of {path}:")
  return evaluate_cli.evaluate(args, cfg, predictor)
