"""The progress line of every long command (train, evaluate, predict, synth, prepare), on stderr:

  LABEL [#########           ] 120/400 UNIT | 1.52 UNIT/s | ETA 00:03:04 | NOTE

rewritten in place. The rate and the ETA count from the first update (``start`` moves that point), so that a jitted
command's first batch, which includes compiling, does not make them lie; until a second update they print ``-``.
"""
import math
import sys
import time

_BAR = 20


def eta_text(seconds: float) -> str:
  """``HH:MM:SS`` (hours past 99 kept whole), or ``--:--:--`` while the rate is unknown."""
  if not math.isfinite(seconds) or seconds < 0:
    return "--:--:--"
  minutes, secs = divmod(int(round(seconds)), 60)
  hours, minutes = divmod(minutes, 60)
  return f"{hours:02d}:{minutes:02d}:{secs:02d}"


class Progress:
  """``update(done)`` redraws the line; ``message(text)`` prints a line above it; ``close()`` ends it."""

  def __init__(self, label: str, total: int, unit: str = "frames", stream=None, enabled: bool = True):
    self.label, self.total, self.unit = label, max(int(total), 1), unit
    self.stream = stream or sys.stderr
    self.enabled = enabled
    self.done = 0
    self._first = None      # (time, done) the rate counts from
    self._open = False

  def start(self, done: int) -> float:
    """The rate counts from now, at ``done`` items -> now (``time.perf_counter``)."""
    self._first = (time.perf_counter(), done)
    return self._first[0]

  def rate(self) -> float:
    """Items per second since the reference point; NaN before any item after it."""
    if self._first is None or self.done <= self._first[1]:
      return float("nan")
    return (self.done - self._first[1]) / max(time.perf_counter() - self._first[0], 1e-9)

  def update(self, done: int, note: str = "") -> None:
    self.done = int(done)
    if self._first is None:
      self.start(self.done)
    if not self.enabled:
      return
    rate = self.rate()
    filled = min(_BAR, _BAR * self.done // self.total)
    rate_text = f"{rate:.2f}" if math.isfinite(rate) else "-"
    eta = (self.total - self.done) / rate if rate > 0 else float("nan")
    self.stream.write(f"\r{self.label} [{'#' * filled}{' ' * (_BAR - filled)}] {self.done}/{self.total} {self.unit} | "
                      f"{rate_text} {self.unit}/s | ETA {eta_text(eta)}" + (f" | {note}   " if note else ""))
    self.stream.flush()
    self._open = True

  def advance(self, n: int, note: str = "") -> None:
    self.update(self.done + n, note)

  def message(self, text: str) -> None:
    if self.enabled:
      self.stream.write(("\n" if self._open else "") + text + "\n")
      self.stream.flush()
      self._open = False

  def close(self) -> None:
    if self.enabled and self._open:
      self.stream.write("\n")
      self.stream.flush()
    self._open = False
