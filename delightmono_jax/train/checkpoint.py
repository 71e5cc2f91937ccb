"""Checkpoints (orbax v1): the whole train state, the data iterator position, the epoch and the config, together.

Each save is atomic (orbax writes a temporary directory and renames it on commit, so a crash while saving never
touches the previous checkpoints). The latest ``keep`` checkpoints are preserved, plus the best one by the validation
metric. A checkpoint records the model config's fingerprint; resuming under another model config is refused.
"""
import json
import pathlib

import jax
import orbax.checkpoint as ocp

from delightmono_jax import __version__
from delightmono_jax import config as config_lib

_policies = ocp.v1.training.preservation_policies
CHECKPOINT_DIR = "checkpoints"


class CheckpointMismatchError(ValueError):
  """The checkpoint was written by a different model config."""


def _checkpoint_root(path) -> pathlib.Path:
  path = pathlib.Path(path)
  return path / CHECKPOINT_DIR if (path / CHECKPOINT_DIR).is_dir() else path


class Checkpoints:
  """Saves and restores training checkpoints under ``workdir/checkpoints``."""

  def __init__(self, workdir, keep: int = 3):
    self.directory = pathlib.Path(workdir).absolute() / CHECKPOINT_DIR  # orbax refuses relative paths
    policy = _policies.AnyPreservationPolicy([
        _policies.LatestN(keep),
        _policies.BestN(get_metric_fn=lambda m: m["value"], reverse=True, n=1,
                        keep_checkpoints_without_metrics=False),
    ])
    self._checkpointer = ocp.v1.training.Checkpointer(self.directory, preservation_policy=policy,
                                                      cleanup_tmp_directories=True)

  @property
  def latest_step(self) -> int | None:
    latest = self._checkpointer.latest
    return None if latest is None else int(latest.step)

  def save(self, state, cfg, epoch: int, data_state, best_metric: float | None = None, metric_name: str = ""):
    """Saves ``state`` at ``state.step``; ``best_metric`` (lower is better) takes part in best-by-validation."""
    meta = {"epoch": int(epoch), "data_iterator": json.dumps(data_state, default=_json_bytes),
            "config": json.dumps(config_lib.to_dict(cfg)), "model_fingerprint": config_lib.model_fingerprint(cfg),
            "version": __version__, "metric_name": metric_name}
    metrics = None if best_metric is None else {"value": float(best_metric)}
    self._checkpointer.save_checkpointables(int(jax.device_get(state.step)), {"state": state, "meta": meta},
                                            metrics=metrics, force=True)

  def wait(self):
    self._checkpointer.wait()

  def restore(self, abstract_state, cfg, step: int | None = None):
    """-> (state, epoch, data iterator state). Raises CheckpointMismatchError for another model config."""
    step = self.latest_step if step is None else step
    if step is None:
      raise FileNotFoundError(f"no checkpoint to resume in {self.directory}")
    meta = self._checkpointer.load_checkpointables(step, {"meta": None})["meta"]
    check_fingerprint(meta, cfg, self.directory / str(step))
    state = self._checkpointer.load_checkpointables(step, {"state": abstract_state})["state"]
    return state, int(meta["epoch"]), json.loads(meta["data_iterator"])

  def close(self):
    self._checkpointer.close()


def _json_bytes(value):
  if isinstance(value, bytes):
    return value.decode("latin-1")
  raise TypeError(f"cannot store {type(value).__name__} in the checkpoint metadata")


def check_fingerprint(meta: dict, cfg, where) -> None:
  saved = meta.get("model_fingerprint")
  if saved != config_lib.model_fingerprint(cfg):
    saved_model = json.loads(meta["config"])["model"] if "config" in meta else "unknown"
    raise CheckpointMismatchError(
        f"checkpoint {where} was written by a different model config (fingerprint {saved}, this config "
        f"{config_lib.model_fingerprint(cfg)}); its model section: {saved_model}; this config's: "
        f"{config_lib.to_dict(cfg)['model']}. Use the config it was trained with, or a new --workdir.")


def _step_dir(path: pathlib.Path) -> tuple[pathlib.Path, int]:
  """A workdir, its checkpoints/ folder, or one step directory -> (checkpoints root, step)."""
  path = pathlib.Path(path).absolute()  # orbax refuses relative paths
  if not path.exists():
    raise FileNotFoundError(f"checkpoint path {path} does not exist")
  if (path / "meta").is_dir() and (path / "state").is_dir():
    return path.parent, int(path.name)
  root = _checkpoint_root(path)
  steps = sorted(int(p.name) for p in root.iterdir() if p.name.isdigit() and (p / "state").is_dir())
  if not steps:
    raise FileNotFoundError(f"no checkpoint found in {path} (expected a training workdir or a checkpoint step "
                            f"directory)")
  return root, steps[-1]


def _inference_abstract(state_metadata) -> dict:
  """The ``params`` and ``batch_stats`` of a saved state as abstract arrays on the default device (so orbax
  restores them there, not onto the saved mesh, and the optimizer state is never read)."""
  device = jax.sharding.SingleDeviceSharding(jax.devices()[0])
  return {key: jax.tree.map(lambda m: jax.ShapeDtypeStruct(m.shape, m.dtype, sharding=device), state_metadata[key])
          for key in ("params", "batch_stats") if key in state_metadata}


def _check_workdir_config(path: pathlib.Path, meta: dict, where) -> None:
  """A workdir's config.json must describe the model of its checkpoints (a resume under another model config
  rewrites config.json before it is refused, for instance)."""
  config_file = path / "config.json"
  if not config_file.is_file():
    return
  recorded = config_lib.from_dict(json.loads(config_file.read_text()))
  if config_lib.model_fingerprint(recorded) != meta.get("model_fingerprint"):
    raise CheckpointMismatchError(
        f"{config_file} describes another model ({config_lib.to_dict(recorded)['model']}) than checkpoint {where} "
        f"(written with {json.loads(meta['config'])['model']}). Pass the checkpoint directory {where} itself to use "
        "the config it was written with.")


def restore_for_inference(path):
  """-> (cfg, variables ``{group: {'params', 'batch_stats'?}}``) from a training workdir (its latest checkpoint) or
  one checkpoint step directory; the arrays lie on the default device. ``cfg`` is the config the checkpoint was
  written with; a workdir whose config.json has another model raises CheckpointMismatchError."""
  root, step = _step_dir(path)
  context = ocp.v1.Context()
  context.pytree.loading.partial_load = True
  checkpointer = ocp.v1.training.Checkpointer(root, context=context)
  try:
    meta = checkpointer.load_checkpointables(step, {"meta": None})["meta"]
    cfg = config_lib.from_dict(json.loads(meta["config"]))
    _check_workdir_config(pathlib.Path(path).absolute(), meta, root / str(step))
    abstract = _inference_abstract(checkpointer.checkpointables_metadata(step).metadata["state"])
    state = checkpointer.load_checkpointables(step, {"state": abstract})["state"]
  finally:
    checkpointer.close()
  params, stats = state["params"], state.get("batch_stats", {})
  return cfg, {g: {"params": p, **({"batch_stats": stats[g]} if g in stats else {})} for g, p in params.items()}
