"""Metrics logging on process 0: JSON lines (one object per logged step), TensorBoard events, a progress line.

The step rate and the ETA count from the end of the run's first step, which includes compiling the step."""
import json
import pathlib
import sys
import time

import jax
import numpy as np

from delightmono_jax.durations import eta_text


class Logger:

  def __init__(self, workdir, total_steps: int, stream=None):
    self.enabled = jax.process_index() == 0
    self.total_steps = total_steps
    self._stream = stream or sys.stderr
    self._started = time.perf_counter()
    self._start = None          # (time, step) at the end of the first step
    self._line_open = False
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

  def images(self, step: int, images: dict) -> None:
    """``images``: name -> ``[H, W, C]`` float in [0, 1]."""
    if not self.enabled:
      return
    for name, image in images.items():
      self._tb.add_image(name, np.clip(np.asarray(image), 0, 1), step, dataformats="HWC")
    self._tb.flush()

  def first_step_done(self, step: int) -> None:
    self._start = (time.perf_counter(), step)
    self.message(f"step {step} done in {self._start[0] - self._started:.1f} s (compiling included)")

  def progress(self, step: int, loss: float, epoch: int) -> None:
    if not self.enabled:
      return
    rate = float("nan")
    if self._start is not None and step > self._start[1]:
      rate = (step - self._start[1]) / max(time.perf_counter() - self._start[0], 1e-9)
    eta = (self.total_steps - step) / rate if rate > 0 else float("nan")
    rate_text = f"{rate:.2f}" if np.isfinite(rate) else "-"
    self._stream.write(f"\rstep {step}/{self.total_steps} epoch {epoch} | {rate_text} steps/s | ETA {eta_text(eta)} | "
                       f"loss {loss:.4f}   ")
    self._stream.flush()
    self._line_open = True

  def message(self, text: str) -> None:
    if self.enabled:
      self._stream.write(("\n" if self._line_open else "") + text + "\n")
      self._stream.flush()
      self._line_open = False

  def close(self) -> None:
    if self.enabled:
      if self._line_open:
        self._stream.write("\n")
      self._jsonl.close()
      self._tb.close()
