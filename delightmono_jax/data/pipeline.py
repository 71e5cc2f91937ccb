"""grain input pipelines: shuffled, augmented, sharded training batches and deterministic evaluation batches.

Training: ``range(len) -> shard by JAX process -> seed -> shuffle -> random_map(load + augment) -> batch
(drop remainder) -> repeat`` as a ``MapDataset``, then ``to_iter_dataset`` (reader threads) and optionally
``mp_prefetch`` (worker processes). Each epoch reshuffles and redraws augmentations (grain folds the epoch into
the seeds), every draw is a function of (seed, epoch, position), so ``train_iterator(start_batch=n)`` resumes exactly
after n batches, with or without worker processes.
Batches hold uint8 ``images``/``images_aug`` [B, F, H, W, 3] (converted to float on the device), float32
``K`` [B, 3, 3], uint8 ``fov_mask`` [B, H, W, 1] and int64 ``index`` [B].
"""
import logging
import signal

import grain
import numpy as np

_log = logging.getLogger(__name__)
TRAIN_KEYS = ("images", "images_aug", "K", "fov_mask", "index")


def _process(shard_by_process: bool, process_index, process_count) -> tuple[int, int]:
  if not shard_by_process:
    return 0, 1
  if process_index is None or process_count is None:
    import jax  # only for multi-host sharding; imported late so that data loading works without JAX set up
    process_index = jax.process_index() if process_index is None else process_index
    process_count = jax.process_count() if process_count is None else process_count
  if not 0 <= process_index < process_count:
    raise ValueError(f"process_index must be in [0, {process_count}), got {process_index}")
  return int(process_index), int(process_count)


def shard_indices(length: int, process_index: int, process_count: int) -> grain.MapDataset:
  """This process's items: ``range(length)`` truncated to a multiple of the process count, then strided,
  so that every process has the same number of items and no item is in two shards."""
  usable = length - length % process_count
  return grain.MapDataset.range(usable)[process_index::process_count]


def steps_per_epoch(dataset, batch_size: int, shard_by_process: bool = True, process_index=None,
                    process_count=None) -> int:
  """Training batches per epoch and process: ``(len(dataset) // process_count) // batch_size``."""
  _, count = _process(shard_by_process, process_index, process_count)
  return (len(dataset) // count) // batch_size


def load_sample(dataset, index: int, rng: np.random.Generator | None, keys=None) -> dict:
  """``dataset.sample(index, rng, uint8=True)``; with ``dataset.skip_bad``, an unreadable item is replaced by the
  next readable one (deterministically) and the skip is logged with the file's name, never silently."""
  index = int(index)
  for attempt in range(len(dataset)):
    candidate = (index + attempt) % len(dataset)
    try:
      item = dataset.sample(candidate, rng, uint8=True)
      return item if keys is None else {k: item[k] for k in keys}
    except (OSError, ValueError) as error:
      if not dataset.skip_bad:
        raise
      dataset.skipped.append(str(error))
      _log.warning("skipping bad item %d (%d skipped so far in this process): %s", candidate,
                   len(dataset.skipped), error)
  raise ValueError(f"{type(dataset).__name__}: every item is unreadable ({len(dataset.skipped)} skipped)")


class _Augmented:
  """grain random map: loads an item and draws its augmentation from grain's per-element generator."""

  def __init__(self, dataset):
    self.dataset = dataset

  def __call__(self, index, rng):
    keys = TRAIN_KEYS + (("pose_gt",) if self.dataset.poses else ())
    return load_sample(self.dataset, index, rng if self.dataset.augment else None, keys)


def train_dataset(dataset, batch_size: int, seed: int, shard_by_process: bool = True, num_epochs=None,
                  process_index=None, process_count=None) -> grain.MapDataset:
  """The training ``MapDataset`` of batches (``num_epochs`` None: repeat forever)."""
  index, count = _process(shard_by_process, process_index, process_count)
  if steps_per_epoch(dataset, batch_size, shard_by_process, index, count) == 0:
    raise ValueError(f"batch_size {batch_size} exceeds this process's {len(dataset) // count} items "
                     f"({len(dataset)} items over {count} process(es))")
  ds = shard_indices(len(dataset), index, count).seed(seed).shuffle()
  ds = ds.random_map(_Augmented(dataset)).batch(batch_size, drop_remainder=True)
  return ds.repeat(num_epochs)


def _leave_ctrl_c_to_the_main_process(worker_index: int, worker_count: int) -> None:
  """A terminal's Ctrl-C reaches the whole process group: a worker that died of it would fail the next batch, so the
  workers ignore it and the training loop, stopping at a step boundary, shuts them down (``train/interrupt.py``)."""
  signal.signal(signal.SIGINT, signal.SIG_IGN)


def train_iterator(dataset, batch_size: int, seed: int, num_workers: int = 0, shard_by_process: bool = True,
                   num_threads: int = 4, prefetch: int = 2, num_epochs=None, process_index=None,
                   process_count=None, start_batch: int = 0):
  """Iterator over training batches (see the module docstring) from batch ``start_batch`` on, the same batches
  whatever ``num_workers``: > 0 adds that many worker processes (``mp_prefetch``), each with ``num_threads``
  reader threads; ``prefetch`` batches are buffered per worker."""
  ds = train_dataset(dataset, batch_size, seed, shard_by_process, num_epochs, process_index, process_count)
  ds = ds[start_batch:] if start_batch else ds
  ids = ds.to_iter_dataset(grain.ReadOptions(num_threads=num_threads,
                                              prefetch_buffer_size=max(prefetch, num_threads, 1)))
  if num_workers > 0:
    ids = ids.mp_prefetch(grain.MultiprocessingOptions(num_workers=num_workers,
                                                       per_worker_buffer_size=max(1, prefetch)),
                          worker_init_fn=_leave_ctrl_c_to_the_main_process)
  return iter(ids)


def _padded_batch(items: list[dict], batch_size: int) -> dict:
  """Stacks items, pads to ``batch_size`` by repeating the last one, adds ``mask`` [B] (True = real item).
  A key whose arrays differ in shape within the batch (e.g. Hamlyn depth of cropped and uncropped sequences)
  is kept as a list of arrays (real items only)."""
  real = len(items)
  items = items + [items[-1]] * (batch_size - real)
  batch = {}
  for key in items[0]:
    values = [np.asarray(item[key]) for item in items]
    if all(v.shape == values[0].shape for v in values):
      batch[key] = np.stack(values)
    else:
      batch[key] = values[:real]
  batch["mask"] = np.arange(batch_size) < real
  return batch


def eval_batches(dataset, batch_size: int, num_threads: int = 4):
  """Deterministic batches over the whole dataset in order, no augmentation (ground truth included), uint8
  images as in training; the last batch is padded to ``batch_size`` with ``mask`` marking real items."""
  ds = grain.MapDataset.range(len(dataset)).map(lambda i: load_sample(dataset, i, None))
  ds = ds.batch(batch_size, batch_fn=lambda items: _padded_batch(list(items), batch_size))
  return iter(ds.to_iter_dataset(grain.ReadOptions(num_threads=num_threads)))
