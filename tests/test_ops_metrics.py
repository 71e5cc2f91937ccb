"""Depth metrics on hand-computed cases (SCARED protocol: mask, median ratio, clip after scaling)."""
import math

import numpy as np
import pytest

from delightmono_jax.ops import metrics


def test_disp_to_depth_range():
  disp, depth = metrics.disp_to_depth(np.array([0.0, 1.0]), 0.1, 100.0)
  np.testing.assert_allclose(depth, [100.0, 0.1])
  np.testing.assert_allclose(disp, [0.01, 10.0])


def test_hand_computed_errors_without_scaling():
  gt = np.array([[2.0, 4.0]])
  pred = np.array([[1.0, 1.0]])
  e = metrics.depth_errors(gt, pred, median_scaling=False)
  assert e["abs_rel"] == pytest.approx((0.5 + 0.75) / 2)
  assert e["sq_rel"] == pytest.approx((1 / 2 + 9 / 4) / 2)
  assert e["rmse"] == pytest.approx(math.sqrt(5.0))
  assert e["rmse_log"] == pytest.approx(math.sqrt((math.log(2) ** 2 + math.log(4) ** 2) / 2))
  assert (e["a1"], e["a2"], e["a3"]) == (0.0, 0.0, 0.0)
  assert e["ratio"] == 1.0


def test_median_scaling_of_scaled_gt_recovers_k_and_zero_error():
  rng = np.random.default_rng(0)
  gt = rng.uniform(5, 100, size=(6, 7))
  e = metrics.depth_errors(gt, gt / 7.5)
  assert e["ratio"] == pytest.approx(7.5)
  assert e["abs_rel"] == pytest.approx(0.0, abs=1e-12)
  assert e["a1"] == 1.0


def test_invalid_gt_is_masked_and_clipping_happens_after_scaling():
  gt = np.array([[10.0, 10.0, 10.0, 0.0, 200.0]])   # 0 and 200 (> 150 mm) are invalid
  pred = np.array([[1.0, 1.0, 100.0, 5.0, 5.0]])
  e = metrics.depth_errors(gt, pred)
  assert e["ratio"] == pytest.approx(10.0)  # median over the three valid pixels only
  # after scaling: 10, 10, 1000 -> clipped to 150; clipping before scaling would give 1000
  assert e["abs_rel"] == pytest.approx((0 + 0 + 14.0) / 3)
  assert e["a1"] == pytest.approx(2 / 3)


def test_empty_ground_truth_raises():
  with pytest.raises(ValueError, match="no valid ground-truth"):
    metrics.depth_errors(np.zeros((3, 3)), np.ones((3, 3)))
