"""Train-step throughput, side by side in one process: the DeLightMono step, the Monodepth2 baseline step (both
JAX, built as the trainer builds them), the PyTorch Monodepth2 step of ``benchmarks/torch_monodepth2.py`` and the
PyTorch DeLightMono step of ``benchmarks/torch_delightmono.py`` in its two gradient routings (``per-group``: one
``autograd.grad`` per parameter group over the shared graph; ``detach``: detaches at the crossings and one
backward).

Per size: images/s (batch / median step time), the process's CPU time per step, compile time, XLA's memory
analysis and FLOPs of each JAX step (torch's conv/matmul FLOPs from FlopCounterMode), the achieved FLOP/s next to
this machine's f32 matmul throughput measured just before, and the ratios the targets name: JAX baseline / torch
baseline throughput >= 1.5; DeLightMono / baseline step time <= 1.6 (JAX); JAX DeLightMono / torch per-group
throughput >= 1.5 and / torch detach >= 1.0; and each framework's DeLightMono achieved FLOP/s against its
Monodepth2 step's. The timed steps alternate between the measurements (one step of each per round, the order
rotated every round) so that a change of machine load affects all of them alike. Optionally the loader's rate on
synthetic-format PNGs.

  python -m benchmarks.train_step [--sizes 256x320 128x160] [--batch 12 4] [--steps 5] [--warmup 1]
                                  [--no-torch] [--torch-variants per-group detach] [--no-loader] [--threads N]
"""
import argparse
import os
import pathlib
import statistics
import tempfile
import time

import numpy as np

from benchmarks.common import (alternating_times, flops_of, matmul_flops_per_second,  # first: XLA flags
                               peak_rss_mib, release_free_heap, step_time_text)
import jax
from delightmono_jax import config, models
from delightmono_jax.train import loss_terms, optimizer, state as state_lib, step as step_lib

CONFIGS = {"baseline": "monodepth2_r18.py", "delightmono": "delightmono_r18.py"}
_CONFIG_DIR = pathlib.Path(__file__).resolve().parents[1] / "configs"
_MIB = 2 ** 20
DIFFERENCES = (
    "JAX: both pose pairs in one batched PoseNet call; smoothness image box-downsampled on device from the uint8 "
    "batch; NHWC; the step also checks finiteness and keeps the old state on a non-finite step.",
    "torch: pose encoder once per pair (BatchNorm stats updated twice); smoothness pyramid pre-resized with the "
    "batch (antialiased bilinear, off the clock); float32 NCHW batch; no finiteness guard.",
    "torch DeLightMono: the JAX step's computation (pose pairs batched, box-downsampled smoothness image, the same "
    "gradients: tests/test_torch_delightmono.py); per-group: four autograd.grad passes, detach: one backward.",
    "All: random init, frames [0,-1,+1], 4 scales upsampled to full resolution, automask, Adam.",
)
# torch_delightmono.VARIANTS, written out: torch is optional, so this module does not import it
TORCH_VARIANTS = ("per-group", "detach")
TARGETS = {"per-group": 1.5, "detach": 1.0}   # JAX DeLightMono / torch DeLightMono throughput


def parse_size(text: str) -> tuple[int, int]:
  try:
    height, width = (int(v) for v in text.lower().split("x"))
  except ValueError:
    raise ValueError(f"--sizes: expected HxW such as 256x320, got {text!r}") from None
  if height % 32 or width % 32:
    raise ValueError(f"--sizes: height and width must be multiples of 32, got {text!r}")
  return height, width


def random_batch(batch_size: int, height: int, width: int, frames: int, seed: int = 0) -> dict:
  """{'images','images_aug': uint8 [B,F,H,W,3], 'K': float32 [B,3,3] pixels} as the loader ships them."""
  rng = np.random.default_rng(seed)
  images = rng.integers(0, 256, (batch_size, frames, height, width, 3), dtype=np.uint8)
  K = np.array([[0.82 * width, 0, 0.5 * width], [0, 1.02 * height, 0.5 * height], [0, 0, 1]], np.float32)
  return {"images": jax.device_put(images), "images_aug": jax.device_put(images.copy()),
          "K": jax.device_put(np.tile(K, (batch_size, 1, 1)))}


class JaxStep:
  """The trainer's step for one config at one size (and config ``overrides``, ``key=value``); ``__call__`` runs one
  step and keeps the returned state (the step donates it)."""

  def __init__(self, name: str, height: int, width: int, batch_size: int, overrides=()):
    path = str(_CONFIG_DIR / CONFIGS[name]) if name in CONFIGS else name   # a label of CONFIGS or a config name
    cfg = config.load_config(path, [f"data.height={height}", f"data.width={width}", f"train.batch_size={batch_size}",
                                    *overrides])
    self.cfg = cfg
    networks = models.build_networks(cfg.model, cfg.train.remat)
    init_rng, state_rng = jax.random.split(jax.random.PRNGKey(cfg.train.seed))
    variables = models.init_variables(networks, init_rng, height, width)
    self.frozen_groups = loss_terms.idle_groups(cfg.loss)
    tx = optimizer.make_optimizer(cfg.optim, models.GROUPS, steps_per_epoch=1000,   # only sets the lr decay step
                                  frozen=self.frozen_groups, fixed=optimizer.fixed_leaves(cfg.model))
    self.state = state_lib.create_train_state(variables, tx, state_rng)
    self.batch = random_batch(batch_size, height, width, len(cfg.data.frame_offsets))
    # AOT-compile the trainer's jitted step itself (donation included), not a re-jit of it.
    start = time.perf_counter()
    self.compiled = step_lib.make_train_step(networks, cfg, tx).lower(self.state, self.batch).compile()
    self.compile_seconds = time.perf_counter() - start
    self.flops = flops_of(self.compiled)
    self.memory = self.compiled.memory_analysis()
    self.metrics = None

  def __call__(self):
    self.state, self.metrics = self.compiled(self.state, self.batch)
    return self.state, self.metrics

  @property
  def loss(self) -> float:
    return float(self.metrics["loss"])


class TorchStep:
  """A torch step: ``torch_monodepth2.build``'s (``variant`` "baseline") or ``torch_delightmono.build``'s for a
  gradient routing; its conv/matmul FLOPs counted by torch's FlopCounterMode on one untimed call."""

  def __init__(self, variant: str, height: int, width: int, batch_size: int):
    from torch.utils.flop_counter import FlopCounterMode

    if variant == "baseline":
      from benchmarks import torch_monodepth2
      self.step_fn, _ = torch_monodepth2.build(batch_size, height, width)
    else:
      from benchmarks import torch_delightmono
      self.step_fn, _ = torch_delightmono.build(batch_size, height, width, variant)
    with FlopCounterMode(display=False) as counter:
      self.loss = self.step_fn()
    self.flops = float(counter.get_total_flops())

  def __call__(self):
    self.loss = self.step_fn()
    return self.loss


def loader_images_per_second(height: int, width: int, batches: int, threads: int) -> float:
  """Training-iterator rate (augment on, 0 workers, alone on the machine) on PNGs written to a temp folder."""
  from benchmarks import data as data_bench
  from delightmono_jax.data import build_dataset
  with tempfile.TemporaryDirectory() as root:
    data_bench.write_dataset(root, 48, height, width)
    dataset = build_dataset("synthetic", root, "train", height, width, (0, -1, 1), augment=True)
    return 12 * data_bench.measure(dataset, 0, batches, threads)   # measure() draws batches of 12


def load() -> str:
  return "load average " + " ".join(f"{v:.2f}" for v in os.getloadavg())


def measure_size(height: int, width: int, batch_size: int, args) -> None:
  print(f"\n== {height}x{width}, batch {batch_size} ({load()})")
  steps = {}
  for name in CONFIGS:
    steps[name] = JaxStep(name, height, width, batch_size)
    memory = steps[name].memory
    print(f"  jax {name:12s} compile {steps[name].compile_seconds:6.1f} s, XLA memory: temp "
          f"{memory.temp_size_in_bytes / _MIB:.0f} MiB + arguments {memory.argument_size_in_bytes / _MIB:.0f} MiB "
          f"= {(memory.temp_size_in_bytes + memory.argument_size_in_bytes) / _MIB:.0f} MiB (outputs "
          f"{memory.output_size_in_bytes / _MIB:.0f} MiB, aliased {memory.alias_size_in_bytes / _MIB:.0f} MiB), "
          f"{steps[name].flops / 1e9:.1f} GFLOP/step (XLA cost analysis)")
  fns = {f"jax {name}": step for name, step in steps.items()}
  for variant in () if args.no_torch else ("baseline", *args.torch_variants):
    start = time.perf_counter()
    fns[f"torch {variant}"] = TorchStep(variant, height, width, batch_size)
    release_free_heap()
    print(f"  torch {variant:12s} build + 1 FLOP-counted step {time.perf_counter() - start:6.1f} s, "
          f"{fns[f'torch {variant}'].flops / 1e9:.1f} GFLOP/step (conv/matmul only, FlopCounterMode)")
  for fn in fns.values():
    for _ in range(args.warmup):
      jax.block_until_ready(fn())
      release_free_heap()
  matmul = matmul_flops_per_second()
  print(f"  f32 matmul 2048^3 (jnp): {matmul / 1e9:.1f} GFLOP/s ({load()})")
  times, cpu_times = alternating_times(fns, args.steps)
  medians = {name: statistics.median(t) for name, t in times.items()}
  achieved = {name: fns[name].flops / seconds for name, seconds in medians.items()}
  print(f"  {args.steps} timed rounds after {args.warmup} warmup ({load()}):")
  for name, seconds in medians.items():
    cpu = statistics.median(cpu_times[name])
    print(f"  {name:16s} {batch_size / seconds:7.2f} images/s, {step_time_text(times[name])}, CPU {1e3 * cpu:.0f} "
          f"ms/step ({cpu / seconds:.2f} cores busy), {fns[name].flops / 1e9:.1f} GFLOP/step, "
          f"{achieved[name] / 1e9:6.1f} GFLOP/s achieved = {100 * achieved[name] / matmul:.0f}% of matmul, last loss "
          f"{fns[name].loss:.4f}")
  print(f"  DeLightMono / baseline step time (jax): {medians['jax delightmono'] / medians['jax baseline']:.2f}"
        f"  (target <= 1.6)")
  flop_ratio = achieved["jax delightmono"] / achieved["jax baseline"]
  print(f"  DeLightMono / baseline achieved FLOP/s (jax): {flop_ratio:.2f}")
  if "torch baseline" in medians:
    print(f"  jax baseline / torch baseline throughput: {medians['torch baseline'] / medians['jax baseline']:.2f}"
          f"  (target >= 1.5)")
  for variant in TORCH_VARIANTS:
    if f"torch {variant}" in medians:
      print(f"  jax delightmono / torch {variant} throughput: "
            f"{medians[f'torch {variant}'] / medians['jax delightmono']:.2f}  (target >= {TARGETS[variant]})")
      print(f"  DeLightMono ({variant}) / baseline achieved FLOP/s (torch): "
            f"{achieved[f'torch {variant}'] / achieved['torch baseline']:.2f}")
  if not args.no_loader:
    rate = loader_images_per_second(height, width, args.loader_batches, args.threads)
    print(f"  loader: {rate:.1f} images/s (batches of 12, augment on, 0 workers, not overlapped with a step) = "
          f"{rate / (batch_size / medians['jax delightmono']):.1f}x the DeLightMono step's rate")
  print(f"  process peak RSS so far {peak_rss_mib():.0f} MiB (JAX and torch share the process)")


def main():
  parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
  parser.add_argument("--sizes", nargs="+", default=["256x320", "128x160"], help="HxW, multiples of 32")
  parser.add_argument("--batch", nargs="+", type=int, default=[12, 4], help="one per size, or one for all")
  parser.add_argument("--steps", type=int, default=5, help="timed rounds (one step of each measurement)")
  parser.add_argument("--warmup", type=int, default=1, help="untimed steps of each before timing")
  parser.add_argument("--no-torch", action="store_true", help="skip the PyTorch steps")
  parser.add_argument("--torch-variants", nargs="*", choices=TORCH_VARIANTS, default=list(TORCH_VARIANTS),
                      help="gradient routings of the torch DeLightMono step to run (none: the torch baseline only)")
  parser.add_argument("--no-loader", action="store_true", help="skip the loader rate")
  parser.add_argument("--loader-batches", type=int, default=5)
  parser.add_argument("--threads", type=int, default=os.cpu_count(),
                      help="torch intra-op threads and loader reader threads (XLA uses all cores)")
  args = parser.parse_args()
  sizes = [parse_size(s) for s in args.sizes]
  if len(args.batch) not in (1, len(sizes)):
    raise ValueError(f"--batch: expected 1 or {len(sizes)} values (one per size), got {args.batch}")
  batches = args.batch * len(sizes) if len(args.batch) == 1 else args.batch
  if args.steps < 1 or args.warmup < 0 or min(batches) < 1:
    raise ValueError(f"--steps >= 1, --warmup >= 0, --batch >= 1 expected, got {args.steps}, {args.warmup}, "
                     f"{batches}")
  print(f"train-step benchmark: jax {jax.__version__} on {jax.devices()[0].device_kind} "
        f"({os.cpu_count()} CPU(s) visible, XLA default thread pool), {load()}")
  if not args.no_torch:
    import torch
    torch.set_num_threads(args.threads)
    print(f"torch {torch.__version__}, {torch.get_num_threads()} intra-op threads")
  for line in DIFFERENCES:
    print(f"  - {line}")
  for (height, width), batch_size in zip(sizes, batches):
    measure_size(height, width, batch_size, args)


if __name__ == "__main__":
  main()
