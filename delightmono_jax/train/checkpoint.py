"""Checkpoints (orbax v1): the whole train state, the epoch and the config, together (the data position is the step:
one batch per step, ``pipeline.train_iterator(start_batch=step)``).

Each save is atomic (orbax writes a temporary directory and renames it on commit, so a crash while saving never
touches the previous checkpoints). Once committed, the sha256 of every file of the step is written to its
``MANIFEST``; a restore verifies it (and that the restored values are finite): a resume falls back to the newest
intact checkpoint, moving damaged ones aside (``damaged-<step>``), and inference refuses a damaged one. The latest
``keep`` checkpoints are preserved, plus the best one by the validation metric. A checkpoint records the model
config's fingerprint; resuming under another model config is refused.
"""
import hashlib
import json
import os
import pathlib

import jax
import numpy as np
import orbax.checkpoint as ocp

from delightmono_jax import __version__
from delightmono_jax import config as config_lib
from delightmono_jax.errors import UserError, first_line

_policies = ocp.v1.training.preservation_policies
CHECKPOINT_DIR = "checkpoints"
MANIFEST = "sha256_manifest.json"


class CheckpointMismatchError(UserError):
  """The checkpoint was written by a different model config, or holds another train state than this config builds."""


def _sha256(path: pathlib.Path) -> str:
  digest = hashlib.sha256()
  with open(path, "rb") as f:
    while chunk := f.read(1 << 20):
      digest.update(chunk)
  return digest.hexdigest()


def write_manifest(step_dir: pathlib.Path) -> None:
  """``step_dir/MANIFEST``: size and sha256 of every file of a committed checkpoint (written atomically)."""
  files = sorted(p for p in step_dir.rglob("*") if p.is_file() and p.name != MANIFEST)
  entries = {str(p.relative_to(step_dir)): {"size": p.stat().st_size, "sha256": _sha256(p)} for p in files}
  partial = step_dir / f".{MANIFEST}.partial"
  partial.write_text(json.dumps(entries, indent=1))
  os.replace(partial, step_dir / MANIFEST)


def manifest_problem(step_dir: pathlib.Path) -> str | None:
  """None when every file listed in the manifest has its recorded size and hash (or the checkpoint predates
  manifests); else what is wrong, naming the file."""
  manifest = step_dir / MANIFEST
  if not manifest.is_file():
    return None
  try:
    entries = json.loads(manifest.read_text())
  except (OSError, ValueError) as error:
    return f"{manifest} cannot be read ({error})"
  for name, entry in entries.items():
    path = step_dir / name
    if not path.is_file():
      return f"{path} is missing"
    if path.stat().st_size != entry["size"]:
      return f"{path} has {path.stat().st_size} bytes, {entry['size']} were saved"
    if _sha256(path) != entry["sha256"]:
      return f"{path} does not match its saved sha256 (damaged bytes)"
  return None


def _nonfinite_problem(tree, where) -> str | None:
  for path, leaf in jax.tree_util.tree_leaves_with_path(tree):
    value = np.asarray(jax.device_get(leaf))
    if np.issubdtype(value.dtype, np.floating) and not np.isfinite(value).all():
      return f"{where}: {jax.tree_util.keystr(path)} holds non-finite values"
  return None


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

  def save(self, state, cfg, epoch: int, best_metric: float | None = None, metric_name: str = "",
           skipped_steps: int = 0):
    """Saves ``state`` at ``state.step``, then its manifest; ``best_metric`` (lower is better) takes part in
    best-by-validation. A failed save raises UserError; the checkpoints saved before are untouched."""
    meta = {"epoch": int(epoch), "config": json.dumps(config_lib.to_dict(cfg)),
            "model_fingerprint": config_lib.model_fingerprint(cfg),
            "version": __version__, "metric_name": metric_name, "skipped_steps": int(skipped_steps)}
    metrics = None if best_metric is None else {"value": float(best_metric)}
    step = int(jax.device_get(state.step))
    try:
      self._checkpointer.save_checkpointables(step, {"state": state, "meta": meta}, metrics=metrics, force=True)
      if jax.process_index() == 0:
        write_manifest(self.directory / str(step))
    except Exception as error:  # a full disk or a lost mount surfaces as many types through orbax
      raise UserError(f"could not save checkpoint {step} in {self.directory} ({first_line(error)}); the "
                      f"checkpoints saved before it are intact: free space or fix the folder, then --resume") from error

  def wait(self):
    self._checkpointer.wait()

  def restore(self, abstract_state, cfg, log=print):
    """The newest intact checkpoint -> (state, meta); damaged newer ones are moved aside to ``damaged-<step>``
    and ``log`` says so. Raises CheckpointMismatchError for another model config or train state (moving nothing),
    UserError when none is intact."""
    damaged = []
    for info in reversed(self._checkpointer.checkpoints):
      step, where = int(info.step), self.directory / str(info.step)
      problem, state, meta = manifest_problem(where), None, None
      if problem is None:
        try:
          meta = self._checkpointer.load_checkpointables(step, {"meta": None})["meta"]
        except Exception as error:  # whatever orbax raises for a truncated or garbled file
          problem = f"{where} cannot be read ({first_line(error)})"
      if problem is None:
        check_fingerprint(meta, cfg, where)
        try:
          saved = self._checkpointer.checkpointables_metadata(step).metadata["state"]
        except Exception as error:
          problem = f"{where} cannot be read ({first_line(error)})"
      if problem is None:
        check_structure(saved, abstract_state, where)
        try:
          state = self._checkpointer.load_checkpointables(step, {"state": abstract_state})["state"]
          problem = _nonfinite_problem(state, where)
        except Exception as error:
          problem = f"{where} cannot be read ({first_line(error)})"
      if problem is None:
        if damaged:
          self._checkpointer.reload()
          log(f"resuming from checkpoint {step}, the newest intact one; moved aside as damaged: {'; '.join(damaged)}")
        return state, meta
      aside = self.directory / f"damaged-{step}"
      if jax.process_index() == 0:
        os.replace(where, aside)
      damaged.append(f"{step} -> {aside.name} ({problem})")
    raise UserError(f"--resume: no intact checkpoint in {self.directory} "
                    f"({'; '.join(damaged) if damaged else 'none was saved'}); run without --resume to start again")

  def close(self):
    self._checkpointer.close()


def check_fingerprint(meta: dict, cfg, where) -> None:
  saved = meta.get("model_fingerprint")
  if saved != config_lib.model_fingerprint(cfg):
    saved_model = json.loads(meta["config"])["model"] if "config" in meta else "unknown"
    raise CheckpointMismatchError(
        f"checkpoint {where} was written by a different model config (fingerprint {saved}, this config "
        f"{config_lib.model_fingerprint(cfg)}); its model section: {saved_model}; this config's: "
        f"{config_lib.to_dict(cfg)['model']}. Use the config it was trained with, or a new --workdir.")


def _leaf_shapes(tree) -> dict:
  """``{"params/depth/...": shape}`` of a train state or of its saved metadata (the two spell paths alike)."""
  def name(key):
    return str(getattr(key, "key", getattr(key, "name", getattr(key, "idx", key))))
  return {"/".join(map(name, path)): tuple(getattr(leaf, "shape", ()))
          for path, leaf in jax.tree_util.tree_flatten_with_path(tree)[0]}


def check_structure(saved_metadata, abstract_state, where) -> None:
  """Refuses, leaving the checkpoint where it is, a saved train state whose arrays differ in name or shape from
  the one this config builds: a resume with settings that change which groups train or how (its optimiser state)."""
  saved, wanted = _leaf_shapes(saved_metadata), _leaf_shapes(abstract_state)
  if saved == wanted:
    return
  differ = [f"{k} {saved[k]} saved, {wanted[k]} here" for k in sorted(saved.keys() & wanted.keys())
            if saved[k] != wanted[k]]
  only_saved, only_here = sorted(saved.keys() - wanted.keys()), sorted(wanted.keys() - saved.keys())
  parts = [f"{len(only_saved)} arrays only in the checkpoint (first: {only_saved[0]})" if only_saved else "",
           f"{len(only_here)} only in this config's state (first: {only_here[0]})" if only_here else "",
           f"{len(differ)} of another shape (first: {differ[0]})" if differ else ""]
  raise CheckpointMismatchError(
      f"checkpoint {where} holds another train state than this config builds: {'; '.join(p for p in parts if p)}. "
      "A setting that decides which networks train or how their optimiser works (loss.use_*, train.pose_source, "
      "optim.*) differs from the run's: resume with the settings it was trained with, or use a new --workdir. "
      "The checkpoint is untouched.")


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
  """-> (cfg, variables ``{group: {'params', 'batch_stats'?}}``) from a training workdir (its latest checkpoint,
  refused if damaged) or one checkpoint step directory; the arrays lie on the default device. ``cfg`` is the config
  the checkpoint was written with; a workdir whose config.json has another model raises CheckpointMismatchError."""
  root, step = _step_dir(path)
  context = ocp.v1.Context()
  context.pytree.loading.partial_load = True
  where = root / str(step)
  problem = manifest_problem(where)
  if problem:
    older = sorted((int(p.name) for p in root.iterdir() if p.name.isdigit() and int(p.name) < step), reverse=True)
    hint = f"; pass an older step directory ({', '.join(str(root / str(s)) for s in older[:3])})" if older else ""
    raise UserError(f"checkpoint {where} is damaged: {problem}{hint}")
  checkpointer = ocp.v1.training.Checkpointer(root, context=context)
  try:
    try:
      meta = checkpointer.load_checkpointables(step, {"meta": None})["meta"]
      cfg = config_lib.from_dict(json.loads(meta["config"]))
    except Exception as error:  # whatever orbax raises for a truncated or garbled file
      raise UserError(f"checkpoint {where} cannot be read ({first_line(error)})") from error
    _check_workdir_config(pathlib.Path(path).absolute(), meta, where)
    try:
      abstract = _inference_abstract(checkpointer.checkpointables_metadata(step).metadata["state"])
      state = checkpointer.load_checkpointables(step, {"state": abstract})["state"]
    except Exception as error:
      raise UserError(f"checkpoint {where} cannot be read ({first_line(error)})") from error
  finally:
    checkpointer.close()
  problem = _nonfinite_problem(state, where)
  if problem:
    raise UserError(f"checkpoint {where} is damaged: {problem}")
  params, stats = state["params"], state.get("batch_stats", {})
  return cfg, {g: {"params": p, **({"batch_stats": stats[g]} if g in stats else {})} for g, p in params.items()}
