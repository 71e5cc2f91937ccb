"""Ctrl-C (SIGINT) and SIGTERM (a scheduler's, a shell's or a session's stop) end a training run at a step boundary,
where the saved state and the data iterator's position agree, so that ``--resume`` is exact."""
import os
import signal
import threading

SIGNALS = (signal.SIGINT, signal.SIGTERM)


class Interrupted(KeyboardInterrupt):
  """The run stopped, at a step boundary and saved, on ``signum``."""

  def __init__(self, signum: int):
    super().__init__(f"{signal.Signals(signum).name}: stopped at a step boundary, saved")
    self.signum = signum


class StopRequest:
  """Between ``install`` and ``restore`` the first SIGINT or SIGTERM only records itself (``signum``) and says so on
  stderr; the loop stops after its current step. A second one acts as it would have before (KeyboardInterrupt, or
  the default end of the process), for a user who will not wait for the step."""

  def __init__(self):
    self.signum, self._previous = None, {}

  def install(self) -> "StopRequest":
    if threading.current_thread() is threading.main_thread():   # handlers can only be set from the main thread
      # a signal the process ignores (SIGINT in a background job, nohup) stays ignored
      self._previous = {s: signal.signal(s, self._handler) for s in SIGNALS if signal.getsignal(s) != signal.SIG_IGN}
    return self

  def restore(self) -> None:
    for s, previous in self._previous.items():
      signal.signal(s, previous)
    self._previous = {}

  def _handler(self, signum, frame):
    self.signum = signum
    self.restore()
    # os.write, not print: a handler that prints while the interrupted code prints fails on a reentrant write
    os.write(2, f"\n{signal.Signals(signum).name} received: stopping after this step, saved for --resume (send it "
                "again to stop at once, without saving the step in progress)\n".encode())
