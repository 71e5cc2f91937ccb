"""The training loop: data, state, the jitted step, validation, checkpoints, logging, exact resume."""
import dataclasses
import json
import pathlib
import sys

import jax
import jax.numpy as jnp
import numpy as np

from delightmono_jax import config as config_lib
from delightmono_jax import models
from delightmono_jax.data import enhance, pipeline
from delightmono_jax.errors import TrainingFailed
from delightmono_jax.reuse import reused
from delightmono_jax.train import data_setup, interrupt, loss_terms, run_dir, run_info, sharding
from delightmono_jax.train.checkpoint import Checkpoints
from delightmono_jax.train.logger import Logger, MetricWindow
from delightmono_jax.train.optimizer import fixed_leaves, learning_rate_schedule, make_optimizer
from delightmono_jax.train.state import create_train_state, merge_variables
from delightmono_jax.train.step import make_train_step, model_outputs

STEP_KEYS = ("images", "images_aug", "K", "fov_mask")


def train_keys(cfg) -> tuple[str, ...]:
  """The batch keys the step reads: the frames, K, the field of view, and the poses when training on them."""
  return STEP_KEYS + (("pose_gt",) if cfg.train.pose_source == "ground_truth" else ())


def idle_groups(cfg) -> tuple[str, ...]:
  """The groups that get no gradient: those without an enabled term, and the pose net under ground-truth poses."""
  return loss_terms.idle_groups(cfg.loss) + (("pose",) if cfg.train.pose_source == "ground_truth" else ())


class NonFiniteLossError(TrainingFailed):
  """A step produced a non-finite loss or gradient (or most steps were skipped as such); the state was saved."""


@dataclasses.dataclass
class TrainResult:
  state: object
  cfg: config_lib.Config
  workdir: pathlib.Path
  history: list            # the logged metrics, one dict per logged step
  validation: list         # one dict per validation
  skipped_steps: int


def initial_variables(networks, cfg, rng) -> dict:
  """Random init, then the groups of ``train.init_weights`` (an import-weights checkpoint), shape-checked."""
  variables = models.init_variables(networks, rng, cfg.data.height, cfg.data.width)
  if not cfg.train.init_weights:
    return variables
  from delightmono_jax.weights import load_variables
  loaded = load_variables(cfg.train.init_weights)
  for group, tree in loaded.items():
    if group not in variables:
      raise ValueError(f"{cfg.train.init_weights}: unknown group {group!r}; expected some of {sorted(variables)}")
    want = jax.tree.map(jnp.shape, variables[group])
    have = jax.tree.map(np.shape, tree)
    if jax.tree.structure(want) != jax.tree.structure(have) or want != have:
      hint = ("model.depth_layers, or model.depth_backbone and model.vit" if group == "depth"
              else f"model.{group}_layers")
      raise ValueError(f"{cfg.train.init_weights}: group {group!r} does not match the model ({hint} or another "
                       "architecture?)")
    variables[group] = jax.tree.map(jnp.asarray, tree)
  return variables


# settings that steer the run (how long, how often, from what, where to) and that no compiled function reads
_RUN_SETTINGS = {"train": ("epochs", "max_steps", "seed", "log_every", "image_every", "checkpoint_every",
                           "keep_checkpoints", "validate", "validate_every", "val_max_batches", "init_weights",
                           "evaluate_test"),
                 "data": ("path", "num_workers", "prefetch")}


def step_config(cfg: config_lib.Config) -> config_lib.Config:
  """``cfg`` with its run settings (``_RUN_SETTINGS``, and the name) at their defaults: what the compiled functions
  are built from, so runs that differ only in those share them, and none can read them."""
  defaults = config_lib.Config()
  replaced = {section: dataclasses.replace(getattr(cfg, section),
                                           **{field: getattr(getattr(defaults, section), field) for field in fields})
              for section, fields in _RUN_SETTINGS.items()}
  return dataclasses.replace(cfg, name=defaults.name, **replaced)


@reused(maxsize=4)
def compiled_functions(networks, cfg, steps_per_epoch: int, mesh):
  """-> (optimiser, jitted step, jitted validation terms, jitted inference) of ``cfg``, a ``step_config``: the same
  for a second run in the process that differs only in its run settings (a resume, a test), so it runs compiled."""
  from delightmono_jax.eval.inference import inference_fn
  tx = make_optimizer(cfg.optim, models.GROUPS, steps_per_epoch, frozen=idle_groups(cfg),
                      fixed=fixed_leaves(cfg.model))
  return tx, make_train_step(networks, cfg, tx, mesh), make_eval_terms(networks, cfg), inference_fn(networks,
                                                                                                     cfg.model)


def _first_nonfinite(metrics: dict) -> list[str]:
  return [k.split("/", 1)[1] for k, v in metrics.items() if k.startswith("finite/") and not bool(v)]


def make_eval_terms(networks, cfg):
  """jitted ``f(variables, batch, rng) -> terms`` with the networks in inference mode (for validation)."""

  @jax.jit
  def fn(variables, batch, rng):
    outputs, _ = model_outputs(networks, cfg, variables, batch, train=False)
    return loss_terms.compute_terms(outputs, batch, cfg, rng)

  return fn


def validate(cfg, variables, dataset, eval_terms, predictor) -> dict:
  """Mean loss terms over the val split and, where it has ground truth, the depth metrics of its protocol."""
  from delightmono_jax.eval import depth_eval, protocols
  totals, count = {}, 0
  gts, disps = [], []
  for i, batch in enumerate(pipeline.eval_batches(dataset, cfg.train.batch_size)):
    if cfg.train.val_max_batches and i >= cfg.train.val_max_batches:
      break
    real = int(np.sum(batch["mask"]))
    terms = jax.device_get(eval_terms(variables, {k: batch[k] for k in train_keys(cfg)}, jax.random.PRNGKey(i)))
    for name, value in terms.items():
      totals[name] = totals.get(name, 0.0) + float(value) * real
    count += real
    if "depth_gt" in batch:
      out = predictor(batch["images"][:, 0])
      for j in range(real):
        gts.append(np.asarray(batch["depth_gt"][j]))
        disps.append(out["disp"][j, ..., 0])
  result = {f"val/{k}": v / max(count, 1) for k, v in totals.items()}
  result["val/loss"] = float(sum(getattr(cfg.loss, f"w_{k}") * v / max(count, 1) for k, v in totals.items()))
  if gts:
    depth = depth_eval.evaluate_depth(gts, disps, protocols.protocol_for(cfg.data.dataset, cfg.data.protocol))
    result.update({f"val/{k}": v for k, v in depth.metrics.items()})
  return result


def _predictor(apply, state):
  variables = merge_variables(state.params, state.batch_stats)
  return lambda images: jax.device_get(apply(variables, images))


def _visuals(predictor, batch) -> dict:
  out = predictor(np.asarray(batch["images_aug"])[:1, 0])
  disp = out["disp"][0]
  return {"input": np.asarray(batch["images_aug"])[0, 0] / 255.0, "disparity": disp / max(float(disp.max()), 1e-6),
          "reflectance": out["reflectance"][0], "illumination": out["light"][0]}


def _say(text: str) -> None:
  if jax.process_index() == 0:
    print(text, file=sys.stderr, flush=True)


def _random_weights_warning(cfg) -> str:
  return (f"warning: data.dataset={cfg.data.dataset!r} is real data, but this run starts from random weights; "
          "the published peers start from an ImageNet encoder: `delightmono import-weights --encoder "
          "resnet18.pth --out weights/imagenet_r18`, then train.init_weights=weights/imagenet_r18")


def train(cfg: config_lib.Config, workdir, data_path: str | None = None, resume: bool = False,
          networks: models.Networks | None = None, allow_config_change: bool = False) -> TrainResult:
  """Trains ``cfg`` (resolved first) in ``workdir``. With ``resume`` continues exactly from the newest intact
  checkpoint there, refusing changed data or training settings unless ``allow_config_change``.

  ``networks`` replaces ``models.build_networks(cfg.model, cfg.train.remat)`` (research forks, fast tests).
  """
  workdir = pathlib.Path(workdir).absolute()
  cfg = config_lib.resolve(cfg)
  sci_weights = str(pathlib.Path(cfg.data.sci_weights).expanduser().absolute()) if cfg.data.sci_weights else ""
  cfg = dataclasses.replace(cfg, data=dataclasses.replace(cfg.data, path=str(data_setup.data_location(cfg, data_path)),
                                                          sci_weights=sci_weights))
  run_dir.check_start(workdir, resume)
  if resume:
    run_dir.check_resume_settings(workdir, cfg, allow_config_change, _say)
  mesh = sharding.make_mesh()
  sharding.check_batch_size(cfg.train.batch_size, mesh)
  run_dir.probe_writable(workdir)
  enhance.from_config(cfg.data)   # a missing enhancer file fails here, before any data is rendered or loaded

  _say(f"loading the data: {cfg.data.dataset} at {cfg.data.path}")
  path = data_setup.resolve_data_path(cfg)
  train_ds = data_setup.make_dataset(cfg, path, "train", augment=cfg.data.augment)
  val_ds = (data_setup.make_dataset(cfg, path, "val", augment=False)
            if cfg.train.validate and data_setup.split_exists(path, "val") else None)

  local_batch = cfg.train.batch_size // jax.process_count()
  steps_per_epoch = pipeline.steps_per_epoch(train_ds, local_batch)
  if steps_per_epoch == 0:
    raise ValueError(f"the train split of {path} has {len(train_ds)} samples: fewer than one batch of "
                     f"{local_batch} per process")
  total_steps = cfg.train.max_steps or cfg.train.epochs * steps_per_epoch

  networks = networks or models.build_networks(cfg.model, cfg.train.remat)
  tx, step_fn, eval_terms, apply = compiled_functions(networks, step_config(cfg), steps_per_epoch, mesh)
  init_rng, state_rng = jax.random.split(jax.random.PRNGKey(cfg.train.seed))
  rep = sharding.replicated(mesh)
  state = jax.jit(lambda: create_train_state(initial_variables(networks, cfg, init_rng), tx, state_rng),
                  out_shardings=rep)()
  run_dir.check_free_space(workdir, sum(x.nbytes for x in jax.tree.leaves(state)))
  checkpoints = Checkpoints(workdir, cfg.train.keep_checkpoints)
  epoch, skipped = 0, 0
  if resume and checkpoints.latest_step is not None:
    abstract = jax.tree.map(lambda x: jax.ShapeDtypeStruct(x.shape, x.dtype, sharding=rep), state)
    state, meta = checkpoints.restore(abstract, cfg, log=_say)
    epoch, skipped = int(meta["epoch"]), int(meta.get("skipped_steps", 0))
  else:
    if resume:
      _say(f"--resume: {workdir} holds no checkpoint yet; starting at step 0")
    if not cfg.train.init_weights and cfg.data.dataset != "synthetic":
      _say(_random_weights_warning(cfg))
  start = int(jax.device_get(state.step))
  if jax.process_index() == 0:
    run_dir.truncate_metrics(workdir, start)
    # written only once a resume has passed the model-fingerprint check, so it always describes the checkpoints
    (workdir / "config.json").write_text(json.dumps(config_lib.to_dict(cfg), indent=2))
    run_info.write(workdir, start)

  schedule = learning_rate_schedule(cfg.optim, steps_per_epoch)
  logger = Logger(workdir, total_steps)
  logger.hyperparameters(config_lib.to_dict(cfg))
  logger.message(f"training {cfg.name}: {len(train_ds)} samples, {steps_per_epoch} steps/epoch, steps {start}->"
                 f"{total_steps}, {mesh.devices.size} device(s), data {path}; protocol {cfg.data.protocol}, depth "
                 f"range {cfg.model.min_depth:g}-{cfg.model.max_depth:g}, init "
                 f"{cfg.train.init_weights or 'random'}; config {workdir / 'config.json'}")
  logger.message("compiling the train step (the first step includes it)")
  history, validations = [], []
  window = MetricWindow()
  save_every = cfg.train.checkpoint_every or steps_per_epoch
  # one batch per step, skipped steps included: the step is the data's position, whatever data.num_workers
  iterator = pipeline.train_iterator(train_ds, local_batch, cfg.train.seed, cfg.data.num_workers,
                                     prefetch=cfg.data.prefetch, start_batch=start)
  stop = interrupt.StopRequest().install()
  mid_step = False   # between drawing a batch and having the state it gives: no state to save that resumes exactly

  def stopped(at: int) -> interrupt.Interrupted:
    logger.message(f"stopped: saved step {at}; continue with --resume")
    return interrupt.Interrupted(stop.signum)

  try:
    for step in range(start, total_steps):
      mid_step = True
      try:
        batch = next(iterator)
      except Exception:
        if stop.signum is None:
          raise
        # the signal reached the data's worker processes too (a process group's SIGTERM) and the batch failed: none
        # was drawn, so the state and the iterator's position still agree
        if checkpoints.latest_step != step:
          checkpoints.save(state, cfg, epoch, skipped_steps=skipped)
        raise stopped(step) from None
      state, metrics = step_fn(state, sharding.shard_batch({k: batch[k] for k in train_keys(cfg)}, mesh))
      mid_step = False
      done = step + 1
      if step == start:
        logger.first_step_done(done)
      epoch = done // steps_per_epoch
      host = jax.device_get(metrics)   # the step has ended anyway: its finiteness decides what happens next
      finite = bool(host["finite"])
      if finite:
        window.add(host)
      if not finite:
        failed = _first_nonfinite(host)
        if not cfg.optim.skip_nonfinite:
          checkpoints.save(state, cfg, epoch, skipped_steps=skipped)
          checkpoints.wait()
          raise NonFiniteLossError(
              f"step {done}: non-finite {', '.join(failed)}; the state before this step was saved to "
              f"{checkpoints.directory} (set optim.skip_nonfinite=true to skip such steps instead)")
        skipped += 1
        logger.message(f"step {done}: skipped, non-finite {', '.join(failed)} ({skipped} skipped so far)")
      if done % cfg.train.log_every == 0 or done == total_steps:
        # a window of skipped steps only: the last step's (non-finite) values, marked as a window of no finite step
        values = window.means() or {**{k: float(v) for k, v in host.items() if not k.startswith("finite")},
                                    "log_window": 0}
        # a skipped step leaves the optimiser's schedule count too: the rate of the last update applied
        values["learning_rate"] = float(schedule(max(step - skipped, 0)))
        values["skipped_steps"] = skipped
        history.append({"step": done, **values})
        logger.scalars(done, values)
        logger.progress(done, values["loss"], epoch)
      if cfg.train.image_every and done % cfg.train.image_every == 0:
        logger.images(done, _visuals(_predictor(apply, state), batch))
      validation_due = done % (cfg.train.validate_every or steps_per_epoch) == 0
      if val_ds is not None and (validation_due or done == total_steps):
        variables = merge_variables(state.params, state.batch_stats)
        logger.message(f"validating at step {done} on {len(val_ds)} samples")
        result = validate(cfg, variables, val_ds, eval_terms, _predictor(apply, state))
        validations.append({"step": done, **result})
        logger.scalars(done, result)
        best = result.get("val/abs_rel", result["val/loss"])
        checkpoints.save(state, cfg, epoch, best_metric=best, skipped_steps=skipped,
                         metric_name="val/abs_rel" if "val/abs_rel" in result else "val/loss")
      elif done % save_every == 0 or done == total_steps or stop.signum is not None:
        checkpoints.save(state, cfg, epoch, skipped_steps=skipped)
      if stop.signum is not None:
        raise stopped(done)
  except KeyboardInterrupt as stopped:
    if not isinstance(stopped, interrupt.Interrupted):
      if mid_step:
        logger.message(f"interrupted during a step: not saved; --resume continues from {checkpoints.directory}'s "
                       "newest checkpoint")
      else:
        checkpoints.save(state, cfg, epoch, skipped_steps=skipped)
        logger.message(f"interrupted: saved step {int(jax.device_get(state.step))}; continue with --resume")
    raise
  finally:
    stop.restore()
    iterator.close()   # its worker processes (data.num_workers) stop now, not whenever it is collected
    checkpoints.wait()
    checkpoints.close()
    logger.close()
  if 2 * skipped > total_steps:
    raise NonFiniteLossError(f"{skipped} of {total_steps} steps were skipped as non-finite (optim.skip_nonfinite); "
                             f"the final state was saved to {checkpoints.directory}, but the run did not train: lower "
                             "optim.learning_rate or set optim.grad_clip_norm")
  return TrainResult(state, cfg, workdir, history, validations, skipped)
