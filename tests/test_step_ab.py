"""``benchmarks/step_ab.py``'s two pieces: a module's old version from git, and swapping its functions in and back."""
import pathlib
import types

import pytest

from benchmarks import step_ab
from delightmono_jax.train import loss_terms

REPO = pathlib.Path(__file__).resolve().parents[1]


def _module(name: str, source: str) -> types.ModuleType:
  module = types.ModuleType(name)
  exec(source, module.__dict__)
  return module


@pytest.mark.skipif(not (REPO / ".git").exists(), reason="not a git checkout")
def test_the_old_version_is_the_committed_source_run_afresh():
  old = step_ab.module_at("delightmono_jax/train/loss_terms.py", "HEAD")
  assert old.compute_terms is not loss_terms.compute_terms
  assert old.compute_terms.__module__ == old.__name__ == "delightmono_jax/train/loss_terms.py@HEAD"
  assert old.TERMS == loss_terms.TERMS
  with pytest.raises(ValueError, match="no_such_file.py"):
    step_ab.module_at("no_such_file.py", "HEAD")


def test_only_the_replacement_s_own_functions_stand_in_and_all_come_back():
  both = "from textwrap import dedent\n"   # a Python function both import: the target's stays
  target = _module("target", both + "def f(): return 'new f'\ndef g(): return 'new g'\ndef h(): return f()\n")
  old = _module("old", both + "def f(): return 'old f'\ndef h(): return f()\ndef only_old(): pass\n")
  original_f, original_h = target.f, target.h
  with step_ab.swapped(target, old) as names:
    assert sorted(names) == ["f", "h"]   # not dedent (imported), not only_old (the target has none)
    assert target.f() == "old f" and target.g() == "new g" and target.h() == "old f"
    assert not hasattr(target, "only_old")
  assert target.f is original_f and target.h is original_h
  with pytest.raises(RuntimeError), step_ab.swapped(target, old):
    raise RuntimeError("a failed compile")
  assert target.f is original_f and target.h is original_h


def test_a_config_change_compares_the_config_with_and_without_the_overrides(monkeypatch):
  built = []
  monkeypatch.setattr(step_ab, "JaxStep", lambda *args, overrides=(): built.append((args, tuple(overrides))))
  args = step_ab.parse_args(["--overrides", "loss.degradation_statistics=joint", "loss.w_degradation=0.1",
                             "--config", "tiny", "--batch", "2"])
  compared, _, _ = step_ab.build_pair(args, 64, 64)
  assert built == [(("tiny", 64, 64, 2), ()),
                   (("tiny", 64, 64, 2), ("loss.degradation_statistics=joint", "loss.w_degradation=0.1"))]
  assert "loss.degradation_statistics=joint loss.w_degradation=0.1" in compared


def test_the_change_is_a_revision_or_overrides_and_a_module_goes_with_a_revision(capsys):
  assert step_ab.parse_args(["--rev", "HEAD"]).module == step_ab.DEFAULT_MODULE
  for argv in ([], ["--rev", "HEAD", "--overrides", "a=1"], ["--overrides", "a=1", "--module", "x.py"]):
    with pytest.raises(SystemExit):
      step_ab.parse_args(argv)
  assert "--module goes with --rev" in capsys.readouterr().err
