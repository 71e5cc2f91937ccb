"""Timing helpers shared by the benchmark scripts (jit, warm-up, block until ready, median of repeats)."""
import ctypes
import ctypes.util
import resource
import statistics
import time

import delightmono_jax  # noqa: F401  (XLA flags before JAX initialises)
import jax
import jax.numpy as jnp


def time_fn(fn, *args, repeats: int = 5, warmup: int = 1) -> float:
  """Median wall time in seconds of ``fn(*args)`` (already jitted), after ``warmup`` calls."""
  for _ in range(warmup):
    jax.block_until_ready(fn(*args))
  times = []
  for _ in range(repeats):
    start = time.perf_counter()
    jax.block_until_ready(fn(*args))
    times.append(time.perf_counter() - start)
  return statistics.median(times)


def release_free_heap() -> None:
  """Hands the C heap's free pages back to the OS (glibc ``malloc_trim``; nothing elsewhere). Between the steps of
  one process: each frees its working set, but glibc keeps freed blocks under its mmap threshold, so without this
  several large steps' peaks add up (the 256x320 batch 12 side-by-side ran out of 24 GiB)."""
  name = ctypes.util.find_library("c")
  libc = ctypes.CDLL(name) if name else None
  if libc is not None and hasattr(libc, "malloc_trim"):
    libc.malloc_trim(0)


def alternating_times(fns: dict, rounds: int) -> tuple[dict, dict]:
  """Wall and process CPU seconds of each of ``fns`` (name -> zero-argument step), one call of each per round and
  the order rotated every round, so that a change of machine load affects all of them alike. The free heap goes
  back to the OS after each call, off the clock (``release_free_heap``)."""
  times = {name: [] for name in fns}
  cpu_times = {name: [] for name in fns}
  names = list(fns)
  for round_index in range(rounds):
    shift = round_index % len(names)
    for name in names[shift:] + names[:shift]:
      cpu_start = time.process_time()
      times[name].append(time_fn(fns[name], repeats=1, warmup=0))
      cpu_times[name].append(time.process_time() - cpu_start)
      release_free_heap()
  return times, cpu_times


def step_time_text(times: list) -> str:
  """"1234.5 ms/step median (min ..., max ...)" of a list of seconds."""
  return (f"{1e3 * statistics.median(times):8.1f} ms/step median (min {1e3 * min(times):.1f}, max "
          f"{1e3 * max(times):.1f})")


def compile_seconds(fn, *args) -> tuple[float, object]:
  """Lowers and compiles ``jax.jit(fn)`` for ``args``; returns (seconds, compiled)."""
  start = time.perf_counter()
  compiled = jax.jit(fn).lower(*args).compile()
  return time.perf_counter() - start, compiled


def flops_of(compiled) -> float:
  analysis = compiled.cost_analysis()
  if isinstance(analysis, (list, tuple)):
    analysis = analysis[0]
  return float(analysis.get("flops", 0.0)) if analysis else 0.0


def matmul_flops_per_second(n: int = 2048, repeats: int = 5) -> float:
  """This machine's f32 matmul throughput (FLOP/s), measured now."""
  a = jax.random.normal(jax.random.PRNGKey(0), (n, n), jnp.float32)
  b = jax.random.normal(jax.random.PRNGKey(1), (n, n), jnp.float32)
  seconds = time_fn(jax.jit(jnp.matmul), a, b, repeats=repeats)
  return 2.0 * n**3 / seconds


def peak_rss_mib() -> float:
  return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
