"""The end of a training run: the test split scored under the config's protocol, printed and saved."""
from delightmono_jax.eval import evaluate
from delightmono_jax.eval.inference import make_pose_predictor, make_predictor
from delightmono_jax.train import data_setup
from delightmono_jax.train.state import merge_variables


def evaluate_test_split(result, data_arg: str | None = None) -> dict | None:
  """Evaluates ``result.state`` on the test split (if the dataset has one) exactly as ``delightmono evaluate``
  would; writes ``workdir/eval/test.{json,csv}``."""
  cfg = result.cfg
  path = data_setup.resolve_data_path(cfg, data_arg)
  if cfg.data.dataset not in evaluate.GROUND_TRUTH_DATASETS or not data_setup.split_exists(path, "test"):
    print(f"no test split with ground truth in {path}: skipping the test evaluation")
    return None
  (result.workdir / "eval").mkdir(exist_ok=True)
  variables = merge_variables(result.state.params, result.state.batch_stats)
  predictor = make_predictor(cfg, variables, "train state")
  # a pose net that was never trained (train.pose_source=ground_truth) is not scored
  pose_predictor = (make_pose_predictor(cfg, variables, "train state", check=False)
                    if cfg.train.pose_source == "network" else None)
  print(f"test split of {path}:")
  report = evaluate.evaluate_model(cfg, predictor, pose_predictor, data=path, split="test", dataset=cfg.data.dataset,
                                   batch_size=cfg.train.batch_size, out=str(result.workdir / "eval" / "test"),
                                   checkpoint=str(result.workdir))
  print(evaluate.summary(report))
  return report
