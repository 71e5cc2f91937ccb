"""Builders that hand back the same jitted function: what may share one, and what may not."""
import dataclasses

from delightmono_jax import config as config_lib
from delightmono_jax.reuse import reused
from delightmono_jax.train.loop import _RUN_SETTINGS, step_config


def test_a_builder_runs_once_per_hashable_arguments_and_each_call_for_unhashable_ones():
  calls = []

  @reused(maxsize=2)
  def build(*args):
    calls.append(args)
    return object()

  assert build(1, (2, 3)) is build(1, (2, 3)) and len(calls) == 1
  assert build(1, (2, 4)) is not build(1, (2, 3)) and len(calls) == 2
  assert build([1]) is not build([1]) and len(calls) == 4   # a list cannot be a key: built anew, not refused


def _changed(value):
  if isinstance(value, bool):
    return not value
  if isinstance(value, (int, float)):
    return value + 3
  return f"{value}-other"


def test_runs_differing_only_in_run_settings_share_a_step_config_and_nothing_else_does():
  base = config_lib.resolve(config_lib.Config())
  run_only = dataclasses.replace(
      base, name="another", **{section: dataclasses.replace(
          getattr(base, section), **{f: _changed(getattr(getattr(base, section), f)) for f in fields})
          for section, fields in _RUN_SETTINGS.items()})
  assert step_config(run_only) == step_config(base) and hash(step_config(run_only)) == hash(step_config(base))
  # every other setting the compiled functions may read keeps runs apart
  for section in ("model", "loss", "optim", "data", "train"):
    for field in dataclasses.fields(getattr(base, section)):
      value = getattr(getattr(base, section), field.name)
      if field.name in _RUN_SETTINGS.get(section, ()) or not isinstance(value, (bool, int, float, str)):
        continue
      other = dataclasses.replace(base, **{section: dataclasses.replace(getattr(base, section),
                                                                        **{field.name: _changed(value)})})
      assert step_config(other) != step_config(base), f"{section}.{field.name}"
