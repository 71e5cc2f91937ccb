import numpy as np
import pytest

from tests import data_trees as trees
from delightmono_jax.data import build_dataset
from delightmono_jax.data import pipeline


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
  root = trees.make_synthetic(str(tmp_path_factory.mktemp("synthetic")), sequences=1, frames=12, height=8,
                              width=10)
  return build_dataset("synthetic", root, "train", 8, 10, (0, -1, 1), augment=True)


def _take(iterator, n):
  return [next(iterator) for _ in range(n)]


def test_batches_are_uint8_with_the_right_frames(dataset):
  batch = next(pipeline.train_iterator(dataset, 2, seed=0, shard_by_process=False))
  assert batch["images"].dtype == np.uint8 and batch["images"].shape == (2, 3, 8, 10, 3)
  assert batch["K"].dtype == np.float32 and batch["K"].shape == (2, 3, 3)
  for images, index in zip(batch["images"], batch["index"]):
    n = dataset.samples[index].frame
    assert trees.decode(images) == [(trees.frame_code(m), 0) for m in (n, n - 1, n + 1)]


def test_starting_at_a_batch_gives_the_batches_after_it_with_or_without_workers(dataset):
  """A resume restarts the pipeline at the step's batch, possibly with another data.num_workers."""
  expected = _take(pipeline.train_iterator(dataset, 3, seed=7, shard_by_process=False), 9)[4:]   # crosses an epoch
  for workers in (0, 2):
    resumed = pipeline.train_iterator(dataset, 3, seed=7, num_workers=workers, shard_by_process=False, start_batch=4)
    try:
      for a, b in zip(expected, _take(resumed, 5), strict=True):
        for key in pipeline.TRAIN_KEYS:
          np.testing.assert_array_equal(a[key], b[key], err_msg=f"{key}, {workers} workers")
    finally:
      resumed.close()
  other = _take(pipeline.train_iterator(dataset, 3, seed=8, shard_by_process=False), 1)[0]
  assert not np.array_equal(other["index"], _take(pipeline.train_iterator(dataset, 3, 7, 0, False), 1)[0]["index"])


def test_epochs_cover_every_item_once_and_reshuffle(dataset):
  steps = pipeline.steps_per_epoch(dataset, 2, shard_by_process=False)
  assert steps == len(dataset) // 2 == 5
  it = pipeline.train_iterator(dataset, 2, seed=1, shard_by_process=False)
  first = np.concatenate([b["index"] for b in _take(it, steps)])
  second = np.concatenate([b["index"] for b in _take(it, steps)])
  assert sorted(first) == sorted(second) == list(range(10))
  assert not np.array_equal(first, second)


def test_sharding_over_two_processes_partitions_the_data(dataset):
  seen = []
  for process in range(2):
    assert pipeline.steps_per_epoch(dataset, 5, True, process, 2) == 1
    it = pipeline.train_iterator(dataset, 5, seed=3, process_index=process, process_count=2)
    seen.append(set(next(it)["index"].tolist()))
  assert not seen[0] & seen[1]
  assert seen[0] | seen[1] == set(range(10)) and len(seen[0]) == len(seen[1]) == 5


def test_augmentation_differs_per_sample_and_is_deterministic(dataset):
  a = _take(pipeline.train_iterator(dataset, 5, seed=0, shard_by_process=False), 2)
  b = _take(pipeline.train_iterator(dataset, 5, seed=0, shard_by_process=False), 2)
  for x, y in zip(a, b):
    np.testing.assert_array_equal(x["images_aug"], y["images_aug"])
  flipped = np.concatenate([batch["K"][:, 0, 2] for batch in a])
  assert len(set(flipped.tolist())) == 2            # some items flipped (cx mirrored), some not


def test_eval_batches_keep_the_last_partial_batch_padded(tmp_path):
  root = trees.make_synthetic(str(tmp_path), sequences=1, frames=7, height=8, width=10)
  ds = build_dataset("synthetic", root, "test", 8, 10, (0,), augment=True)   # eval never augments
  batches = list(pipeline.eval_batches(ds, 2))
  assert len(batches) == 3
  assert batches[-1]["mask"].tolist() == [True, False]
  np.testing.assert_array_equal(np.concatenate([b["index"][b["mask"]] for b in batches]), np.arange(5))
  assert batches[0]["depth_gt"].shape == (2, 8, 10)
  np.testing.assert_array_equal(batches[0]["images"][0], np.round(ds.sample(0)["images"] * 255))


def test_skip_bad_replaces_an_unreadable_item_and_counts_it(tmp_path):
  root = trees.make_synthetic(str(tmp_path), sequences=1, frames=6, height=8, width=10)
  with open(f"{root}/seq_000/rgb/000002.png", "wb") as f:
    f.write(b"broken")
  strict = build_dataset("synthetic", root, "train", 8, 10, (0,), augment=False)
  with pytest.raises(ValueError, match="000002.png"):
    list(pipeline.eval_batches(strict, 4))
  lenient = build_dataset("synthetic", root, "train", 8, 10, (0,), augment=False, skip_bad=True)
  batch = next(pipeline.eval_batches(lenient, 4, num_threads=1))
  assert batch["index"].tolist() == [0, 2, 2, 3] and len(lenient.skipped) == 1


def test_batch_larger_than_the_shard_is_an_error(dataset):
  with pytest.raises(ValueError, match="batch_size 6"):
    pipeline.train_iterator(dataset, 6, seed=0, process_index=0, process_count=2)


@pytest.mark.slow
def test_worker_processes_give_the_same_batches(dataset):
  serial = _take(pipeline.train_iterator(dataset, 2, seed=5, shard_by_process=False), 3)
  it = pipeline.train_iterator(dataset, 2, seed=5, num_workers=1, shard_by_process=False)
  try:
    for a, b in zip(serial, _take(it, 3)):
      np.testing.assert_array_equal(a["images_aug"], b["images_aug"])
  finally:
    it.close()
