"""Metrics logging on process 0: JSON lines (one object per logged step), TensorBoard events, a progress line."""
import json
import pathlib
import sys
import time

import jax
import numpy as np


class Logger:

  def __init__(self, workdir, total_steps: int, start_step: int = 0, stream=sys.stderr):
    self.enabled = jax.process_index() == 0
    self.total_steps = total_steps
    self._stream = stream
    self._start = (time.perf_counter(), start_step)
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

  def progress(self, step: int, loss: float, epoch: int) -> None:
    if not self.enabled:
      return
    start_time, start_step = self._start
    elapsed = time.perf_counter() - start_time
    rate = (step - start_step) / elapsed if elapsed > 0 else 0.0
    eta = (self.total_steps - step) / rate if rate > 0 else float("nan")
    eta_text = time.strftime("%H:%M:%S", time.gmtime(eta)) if np.isfinite(eta) else "--:--:--"
    self._stream.write(f"\rstep {step}/{self.total_steps} epoch {epoch} | {rate:.2f} steps/s | ETA {eta_text} | "
                       f"loss {loss:.4f}   ")
    self._stream.flush()

  def message(self, text: str) -> None:
    if self.enabled:
      self._stream.write(("\n" if text else "") + text + "\n")
      self._stream.flush()

  def close(self) -> None:
    if self.enabled:
      self._jsonl.close()
      self._tb.close()
