"""What a training run checks in its workdir before it trains: a fresh run or a resume, writable with room to
save, the same data and training settings as the run it continues, and metrics that end at the restored step."""
import json
import os
import pathlib
import shutil

from delightmono_jax import config as config_lib
from delightmono_jax.errors import UserError

# Settings a resume must keep (the model's are checked by its fingerprint): the losses, the optimiser, the data and
# the batches; the step budget, logging, checkpointing and data-loading speed may change.
_FREE_DATA = ("num_workers", "prefetch")
_GUARDED_TRAIN = ("batch_size", "seed", "pose_source", "ground_truth_pose_scale")


def check_start(workdir: pathlib.Path, resume: bool) -> None:
  """A fresh run needs a workdir without checkpoints; a resume needs one that has been trained in."""
  checkpoints = workdir / "checkpoints"
  saved = checkpoints.is_dir() and any(p.name.isdigit() for p in checkpoints.iterdir())
  if not resume and saved:
    raise FileExistsError(f"{workdir} already holds checkpoints; pass --resume to continue, or a new --workdir")
  if resume and not saved and (workdir / "config.json").is_file():
    raise UserError(f"--resume: the run in {workdir} saved no checkpoint (its first save failed or was "
                    "interrupted); run without --resume to start it again from step 0")


def probe_writable(workdir: pathlib.Path) -> None:
  """Creates ``workdir`` and writes a file there, so that a read-only or full disk fails before training."""
  probe = workdir / f".write-probe-{os.getpid()}"
  try:
    workdir.mkdir(parents=True, exist_ok=True)
    probe.write_bytes(b"\0" * 4096)
  except OSError as error:
    raise UserError(f"workdir {workdir} is not writable ({error.strerror or error}); choose another "
                    "--workdir") from error
  finally:
    probe.unlink(missing_ok=True)


def check_free_space(workdir: pathlib.Path, checkpoint_bytes: int) -> None:
  free = shutil.disk_usage(workdir).free
  if free < checkpoint_bytes:
    raise UserError(f"workdir {workdir} has {free / 2**20:.0f} MiB free, but one checkpoint of this model takes "
                    f"about {checkpoint_bytes / 2**20:.0f} MiB; free space or choose another --workdir")


def _flatten(tree: dict, prefix: str = "") -> dict:
  flat = {}
  for key, value in tree.items():
    if isinstance(value, dict):
      flat.update(_flatten(value, f"{prefix}{key}."))
    else:
      flat[f"{prefix}{key}"] = tuple(value) if isinstance(value, list) else value
  return flat


def _guarded(key: str) -> bool:
  section, _, name = key.partition(".")
  if section == "train":
    return name in _GUARDED_TRAIN
  if section == "data":
    return name not in _FREE_DATA
  return section in ("loss", "optim")


def setting_changes(workdir: pathlib.Path, cfg) -> tuple[list[str], list[str]]:
  """-> (guarded changes, other changes) of ``cfg`` against ``workdir/config.json``, as ``key: old -> new``."""
  recorded = workdir / "config.json"
  if not recorded.is_file():
    return [], []
  try:
    old = _flatten(config_lib.to_dict(config_lib.from_dict(json.loads(recorded.read_text()))))
  except ValueError as error:
    raise UserError(f"{recorded} is not valid JSON ({error}); restore it or use a new --workdir") from error
  new = _flatten(config_lib.to_dict(cfg))
  changes = {k: f"{k}: {old[k]!r} -> {new[k]!r}" for k in new if k in old and old[k] != new[k]
             and not (k == "data.path" and not old[k])}
  guarded = [text for k, text in changes.items() if _guarded(k)]
  return guarded, [text for k, text in changes.items() if not _guarded(k)]


def check_resume_settings(workdir: pathlib.Path, cfg, allow_changes: bool, log) -> None:
  """Refuses a resume that would change the data or the training, unless ``allow_changes``; states every change."""
  guarded, other = setting_changes(workdir, cfg)
  if guarded and not allow_changes:
    raise UserError(f"--resume: this config changes the data or training settings of the run in {workdir}: "
                    f"{'; '.join(guarded)}. Pass --allow-config-change to continue anyway (recorded in "
                    "config.json), or use a new --workdir")
  if guarded or other:
    log(f"resuming with changed settings (recorded in config.json): {'; '.join(guarded + other)}")


def truncate_metrics(workdir: pathlib.Path, step: int) -> None:
  """Drops the rows of ``metrics.jsonl`` past ``step`` (a run interrupted after its last checkpoint logged them;
  the resumed run logs them again)."""
  path = workdir / "metrics.jsonl"
  if not path.is_file():
    return
  lines = path.read_text(encoding="utf-8").splitlines(keepends=True)
  kept = [line for line in lines if _row_step(line) <= step]
  if len(kept) != len(lines):
    partial = path.with_name(".metrics.jsonl.partial")
    partial.write_text("".join(kept), encoding="utf-8")
    os.replace(partial, path)


def _row_step(line: str) -> float:
  try:
    return json.loads(line)["step"]
  except (ValueError, KeyError, TypeError):
    return float("inf")  # a row cut by a crash
