"""Metrics logging on process 0: JSON lines (one object per logged step), TensorBoard events, a progress line.

A logged training scalar (``loss``, ``loss/*``, ...) is the mean over the logging window: the finite steps since
the previous row (``train.log_every`` steps, fewer at a resume or the run's end); ``log_window`` says how many. A
validation row holds the validation's own values. The step rate and the ETA count from the end of the run's first
step, which includes compiling the step."""
import json
import pathlib
import time

import jax
import numpy as np

from delightmono_jax.progress import Progress


class MetricWindow:
  """Sums of the steps' scalar metrics since the last ``means()``."""

  def __init__(self):
    self._sums, self._count = {}, 0

  def add(self, metrics: dict) -> None:
    for key, value in metrics.items():
      if not key.startswith("finite"):
        self._sums[key] = self._sums.get(key, 0.0) + float(value)
    self._count += 1

  def means(self) -> dict:
    """-> {name: mean over the window, "log_window": its number of steps} and a new window; {} if it is empty."""
    if not self._count:
      return {}
    means = {key: total / self._count for key, total in self._sums.items()}
    means["log_window"] = self._count
    self._sums, self._count = {}, 0
    return means


class Logger:

  def __init__(self, workdir, total_steps: int, stream=None):
    self.enabled = jax.process_index() == 0
    self.total_steps = total_steps
    self._started = time.perf_counter()
    self._bar = Progress("train", total_steps, "steps", stream, self.enabled)
    if not self.enabled:
      return
    workdir = pathlib.Path(workdir)
    self._jsonl = open(workdir / "metrics.jsonl", "a", encoding="utf-8")
    from tensorboardX import SummaryWriter  # imported lazily: it is slow to import
    self._tb = SummaryWriter(str(workdir / "tensorboard"))

  def scalars(self, step: int, values: dict) -> None:
    if not self.enabled:
      return
    clean = {k: float(v) for k, v in values.items()}
    self._jsonl.write(json.dumps({"step": int(step), **clean}) + "\n")
    self._jsonl.flush()
    for key, value in clean.items():
      self._tb.add_scalar(key, value, step)

  def hyperparameters(self, config: dict) -> None:
    """The config as TensorBoard hyperparameters (``section.name``, tuples as text) and as a text panel."""
    if not self.enabled:
      return
    from tensorboardX.summary import hparams
    flat = {f"{section}.{name}": value if isinstance(value, (bool, int, float, str)) else json.dumps(value)
            for section, values in config.items() if isinstance(values, dict) for name, value in values.items()}
    flat.update({k: v for k, v in config.items() if isinstance(v, (bool, int, float, str))})
    for summary in hparams(flat, {"val/abs_rel": None, "val/loss": None, "loss": None}):
      self._tb.file_writer.add_summary(summary)
    self._tb.add_text("config", "```\n" + json.dumps(config, indent=2) + "\n```", 0)
    self._tb.flush()

  def images(self, step: int, images: dict) -> None:
    """``images``: name -> ``[H, W, C]`` float in [0, 1]."""
    if not self.enabled:
      return
    for name, image in images.items():
      self._tb.add_image(name, np.clip(np.asarray(image), 0, 1), step, dataformats="HWC")
    self._tb.flush()

  def first_step_done(self, step: int) -> None:
    now = self._bar.start(step)
    self.message(f"step {step} done in {now - self._started:.1f} s (compiling included)")

  def progress(self, step: int, loss: float, epoch: int) -> None:
    self._bar.update(step, f"epoch {epoch}, loss {loss:.4f}")

  def message(self, text: str) -> None:
    self._bar.message(text)

  def close(self) -> None:
    self._bar.close()
    if self.enabled:
      self._jsonl.close()
      self._tb.close()
