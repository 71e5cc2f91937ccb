"""Ctrl-C and SIGTERM: the first is recorded and the handlers go back; the second acts as before."""
import os
import signal
import types

import pytest

from delightmono_jax import cli
from delightmono_jax.train import interrupt


pytestmark = pytest.mark.usefixtures("python_signal_handlers")


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM])
def test_the_first_signal_is_recorded_and_the_previous_handlers_come_back(signum):
  before = {s: signal.getsignal(s) for s in interrupt.SIGNALS}
  stop = interrupt.StopRequest().install()
  assert all(signal.getsignal(s) is not before[s] for s in interrupt.SIGNALS)
  os.kill(os.getpid(), signum)
  assert stop.signum == signum
  assert {s: signal.getsignal(s) for s in interrupt.SIGNALS} == before
  assert "SIGTERM" in str(interrupt.Interrupted(signal.SIGTERM))


def test_an_ignored_signal_stays_ignored():
  signal.signal(signal.SIGINT, signal.SIG_IGN)
  stop = interrupt.StopRequest().install()
  try:
    assert signal.getsignal(signal.SIGINT) == signal.SIG_IGN and signal.getsignal(signal.SIGTERM) != signal.SIG_DFL
  finally:
    stop.restore()
  assert signal.getsignal(signal.SIGTERM) == signal.SIG_DFL


def test_a_second_ctrl_c_interrupts_at_once():
  stop = interrupt.StopRequest().install()
  try:
    os.kill(os.getpid(), signal.SIGINT)
    with pytest.raises(KeyboardInterrupt) as raised:
      os.kill(os.getpid(), signal.SIGINT)
    assert not isinstance(raised.value, interrupt.Interrupted)
  finally:
    stop.restore()


@pytest.mark.parametrize("stopped, code, says", [
    (interrupt.Interrupted(signal.SIGTERM), 143, "SIGTERM: stopped at a step boundary, saved"),
    (KeyboardInterrupt(), 130, "interrupted")])
def test_the_command_line_ends_a_stopped_command_with_128_plus_the_signal(stopped, code, says, monkeypatch, capsys):
  def run(args):
    raise stopped

  monkeypatch.setattr(cli.importlib, "import_module", lambda name: types.SimpleNamespace(
      add_arguments=lambda parser: None, run=run))
  assert cli.main(["train"]) == code
  assert capsys.readouterr().err.strip() == f"delightmono train: {says}"
