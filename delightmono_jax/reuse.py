"""Builders of jitted functions that hand back the same function for the same arguments.

A jitted function compiles once per input signature, but a new one (a new closure) traces and lowers again even
when XLA's persistent cache spares the compile. Building it through :func:`reused` lets a second call in one
process (a resume, another predictor, the tests) run what the first compiled.
"""
import functools


def reused(maxsize: int):
  """``functools.lru_cache(maxsize)`` for a builder of jitted functions; arguments that cannot be hashed (a fork's
  module with a list field) build anew each call."""
  def wrap(builder):
    cached = functools.lru_cache(maxsize)(builder)

    @functools.wraps(builder)
    def build(*args):
      try:
        hash(args)
      except TypeError:
        return builder(*args)
      return cached(*args)

    build.cache_clear = cached.cache_clear
    return build
  return wrap
