"""Evaluation protocols, depth scores, illumination strata and decomposition scores (numpy only)."""
import math

import cv2
import numpy as np
import pytest
import scipy.stats

from delightmono_jax.eval import decomposition, depth_eval, protocols, stratified

NAMES = ("abs_rel", "sq_rel", "rmse", "rmse_log", "a1", "a2", "a3")


def af_sfmlearner_reference(gt_depths, pred_disps, lo=1e-3, hi=150.0):
  """AF-SfMLearner's evaluate_depth.py loop, written out independently (numpy + cv2)."""
  errors, ratios = [], []
  for gt, disp in zip(gt_depths, pred_disps):
    h, w = gt.shape
    pred = 1.0 / cv2.resize(disp.astype(np.float32), (w, h))
    mask = np.logical_and(gt > lo, gt < hi)
    g, p = gt[mask].astype(np.float64), pred[mask].astype(np.float64)
    ratio = np.median(g) / np.median(p)
    ratios.append(ratio)
    p = p * ratio
    p[p < lo] = lo
    p[p > hi] = hi
    thresh = np.maximum(g / p, p / g)
    errors.append([np.mean(np.abs(g - p) / g), np.mean((g - p) ** 2 / g), np.sqrt(np.mean((g - p) ** 2)),
                   np.sqrt(np.mean((np.log(g) - np.log(p)) ** 2)), (thresh < 1.25).mean(),
                   (thresh < 1.25 ** 2).mean(), (thresh < 1.25 ** 3).mean()])
  return np.array(errors), np.array(ratios)


def random_frames(n, rng, gt_shape=(24, 30), pred_shape=(16, 20)):
  gts, disps = [], []
  for _ in range(n):
    gt = rng.uniform(20, 170, gt_shape)            # some pixels above the 150 mm cap
    gt[rng.random(gt_shape) < 0.2] = 0.0           # invalid pixels
    gts.append(gt)
    disps.append(rng.uniform(0.5, 3.0, pred_shape + (1,)).astype(np.float32))
  return gts, disps


def test_scared_af_mask_is_open_interval_of_caps():
  gt = np.array([[0.0, 5e-4, 1e-3, 0.01, 149.9, 150.0, 200.0]])
  mask = protocols.get_protocol("scared_af").valid_mask(gt)
  np.testing.assert_array_equal(mask, [[False, False, False, True, True, False, False]])


def test_synthetic_and_hamlyn_presets_and_their_masks():
  synthetic = protocols.get_protocol("synthetic")
  gt = np.array([[0.0, 1.0, 1.5, 150.0, 299.0, 300.0]])
  np.testing.assert_array_equal(synthetic.valid_mask(gt), [[False, False, True, True, True, False]])
  hamlyn = protocols.get_protocol("hamlyn_endodac")
  assert (hamlyn.min_depth, hamlyn.max_depth, hamlyn.scaling, hamlyn.clip) == (1e-3, 150.0, "median", True)
  assert "180:590" in hamlyn.describe()


def test_crop_mask_keeps_only_the_box():
  proto = protocols.Protocol("crop", crop=(0.5, 1.0, 0.25, 0.75))
  mask = proto.valid_mask(np.full((4, 8), 10.0))
  expected = np.zeros((4, 8), bool)
  expected[2:4, 2:6] = True
  np.testing.assert_array_equal(mask, expected)


def test_describe_names_every_choice():
  text = protocols.get_protocol("scared_af").describe()
  for part in ("scared_af", "0.001 < gt < 150", "median scaling per frame", "clip to [0.001, 150]", "disparity"):
    assert part in text


@pytest.mark.parametrize("kwargs", [dict(scaling="mean"), dict(scale_scope="video"), dict(min_depth=5, max_depth=1),
                                    dict(crop=(0.5, 0.2, 0, 1)), dict(resize="nearest")])
def test_bad_protocol_options_raise(kwargs):
  with pytest.raises(ValueError, match="protocol"):
    protocols.Protocol("bad", **kwargs)


def test_unknown_preset_lists_presets():
  with pytest.raises(ValueError, match="scared_af"):
    protocols.get_protocol("kitti")


def test_scared_af_matches_independent_af_sfmlearner_loop():
  gts, disps = random_frames(5, np.random.default_rng(0))
  result = depth_eval.evaluate_depth(gts, disps, protocols.get_protocol("scared_af"))
  errors, ratios = af_sfmlearner_reference(gts, [d[..., 0] for d in disps])
  for i, name in enumerate(NAMES):
    assert result.metrics[name] == pytest.approx(errors[:, i].mean(), rel=1e-5)
  np.testing.assert_allclose(result.ratios, ratios, rtol=1e-5)
  stats = result.ratio_stats()
  assert stats["std_over_median"] == pytest.approx(np.std(ratios / np.median(ratios)))
  assert result.num_frames == 5 and result.dropped_frames == []


def test_confidence_interval_is_student_t_over_frames():
  gts, disps = random_frames(4, np.random.default_rng(1))
  result = depth_eval.evaluate_depth(gts, disps, protocols.get_protocol("scared_af"))
  errors, _ = af_sfmlearner_reference(gts, [d[..., 0] for d in disps])
  for i, name in enumerate(NAMES):
    lo, hi = scipy.stats.t.interval(0.95, 3, loc=errors[:, i].mean(), scale=scipy.stats.sem(errors[:, i]))
    np.testing.assert_allclose(result.ci95[name], (lo, hi), rtol=1e-5, atol=1e-12)


def test_scaled_prediction_has_zero_error_and_ratio_k():
  rng = np.random.default_rng(2)
  gt = rng.uniform(30, 140, (8, 10))
  disp = 1.0 / (gt / 7.0)                        # depth 7x too small, same size as gt: resize is the identity
  result = depth_eval.evaluate_depth([gt, gt], [disp, disp], protocols.get_protocol("scared_af"))
  assert result.metrics["abs_rel"] == pytest.approx(0.0, abs=1e-6)
  assert result.metrics["a1"] == 1.0
  np.testing.assert_allclose(result.ratios, [7.0, 7.0], rtol=1e-5)


def test_least_squares_and_no_scaling():
  rng = np.random.default_rng(3)
  gt = rng.uniform(30, 140, (8, 10))
  noisy = gt * rng.uniform(0.9, 1.1, gt.shape)
  disp = 3.0 / noisy
  ls = depth_eval.evaluate_depth([gt], [disp], protocols.Protocol("ls", scaling="least_squares"))
  p = noisy / 3.0
  assert ls.ratios[0] == pytest.approx(np.sum(gt * p) / np.sum(p * p), rel=1e-5)
  none = depth_eval.evaluate_depth([gt], [disp], protocols.Protocol("none", scaling="none"))
  assert none.metrics["abs_rel"] == pytest.approx(np.mean(np.abs(gt - p) / gt), rel=1e-5)
  assert none.ratio_stats() == {}


def test_fixed_scale_factor_and_no_clip():
  gt = np.full((4, 4), 100.0)
  disp = np.full((4, 4), 1.0 / 50.0)             # depth 50
  fixed = depth_eval.evaluate_depth([gt], [disp], protocols.Protocol("f", scaling="none", scale_factor=2.0))
  assert fixed.metrics["abs_rel"] == pytest.approx(0.0, abs=1e-6)
  clipped = depth_eval.evaluate_depth([gt], [disp], protocols.Protocol("c", scaling="none", scale_factor=4.0,
                                                                       max_depth=150.0))
  assert clipped.metrics["abs_rel"] == pytest.approx(0.5)       # 200 clipped to 150
  unclipped = depth_eval.evaluate_depth([gt], [disp], protocols.Protocol("u", scaling="none", scale_factor=4.0,
                                                                         clip=False))
  assert unclipped.metrics["abs_rel"] == pytest.approx(1.0)


def test_per_sequence_scaling_shares_one_ratio():
  rng = np.random.default_rng(4)
  gts = [rng.uniform(30, 140, (6, 6)) for _ in range(4)]
  disps = [1.0 / (g / k * rng.uniform(0.95, 1.05, g.shape)) for g, k in zip(gts, (2.0, 2.0, 5.0, 5.0))]
  proto = protocols.Protocol("seq", scale_scope="sequence")
  result = depth_eval.evaluate_depth(gts, disps, proto, sequences=["a", "a", "b", "b"])
  assert len(result.ratios) == 2
  np.testing.assert_allclose(result.ratios, [2.0, 5.0], rtol=0.05)
  frame_ratios = [f["ratio"] for f in result.per_frame]
  assert frame_ratios[0] == frame_ratios[1] and frame_ratios[2] == frame_ratios[3]
  pooled_a = np.concatenate([gts[0].ravel(), gts[1].ravel()])
  pred_a = np.concatenate([1.0 / disps[0].ravel(), 1.0 / disps[1].ravel()])
  assert frame_ratios[0] == pytest.approx(np.median(pooled_a) / np.median(pred_a), rel=1e-5)
  with pytest.raises(ValueError, match="sequence id"):
    depth_eval.evaluate_depth(gts, disps, proto)


def test_empty_ground_truth_frames_are_dropped_and_counted():
  gt = np.full((4, 4), 50.0)
  disp = np.full((4, 4), 0.02)
  result = depth_eval.evaluate_depth([gt, np.zeros((4, 4)), gt, np.full((4, 4), 500.0)], [disp] * 4,
                                     protocols.get_protocol("scared_af"))
  assert result.num_frames == 2 and result.dropped_frames == [1, 3]
  report = result.to_dict()
  assert report["num_dropped_empty_gt"] == 2 and report["protocol"]["name"] == "scared_af"
  assert "2 dropped" in result.table() and "scared_af" in result.table()
  with pytest.raises(ValueError, match="no frame has a valid"):
    depth_eval.evaluate_depth([np.zeros((4, 4))], [disp], protocols.get_protocol("scared_af"))


def test_bad_shapes_and_counts_raise():
  with pytest.raises(ValueError, match="ground-truth depths but"):
    depth_eval.evaluate_depth([np.ones((4, 4))], [], protocols.get_protocol("scared_af"))
  with pytest.raises(ValueError, match="predicted disparity"):
    depth_eval.evaluate_depth([np.ones((4, 4)) * 10], [np.ones((2, 4, 4))], protocols.get_protocol("scared_af"))


def test_stratified_errors_isolate_the_dark_quarter():
  rng = np.random.default_rng(5)
  gt = rng.uniform(30, 140, (16, 16))
  light = rng.permutation(np.arange(256.0)).reshape(16, 16)     # distinct values: exact quartiles
  pred = gt.copy()
  dark = light < 64
  pred[dark] *= 1.5
  out = stratified.stratified_errors([gt], [1.0 / pred], [light],
                                     protocols.Protocol("n", scaling="none", max_depth=1000.0))
  assert [b["num_pixels"] for b in out["bins"]] == [64, 64, 64, 64]
  assert out["bins"][0]["metrics"]["abs_rel"] == pytest.approx(0.5)
  for b in out["bins"][1:]:
    assert b["metrics"]["abs_rel"] == pytest.approx(0.0, abs=1e-6)


def test_stratified_edges_are_global_over_frames_and_brightness():
  gt = np.full((4, 4), 50.0)
  bright, dark = np.full((4, 4, 3), 0.8), np.full((4, 4, 3), 0.1)
  out = stratified.stratified_errors([gt, gt], [np.full((4, 4), 0.02)] * 2,
                                     [stratified.brightness(dark), stratified.brightness(bright)],
                                     protocols.get_protocol("synthetic"), num_bins=2)
  assert out["edges"] == pytest.approx([0.1, 0.45, 0.8])
  assert [b["num_frames"] for b in out["bins"]] == [1, 1]


def test_scale_invariant_error_and_pearson():
  rng = np.random.default_rng(6)
  albedo = rng.uniform(0.1, 1.0, (8, 8, 3))
  assert decomposition.scale_invariant_error(0.3 * albedo, albedo) == pytest.approx(0.0, abs=1e-12)
  a = np.zeros((2, 2)); a[0] = 1.0
  b = np.zeros((2, 2)); b[1] = 1.0
  assert decomposition.scale_invariant_error(a, b) == pytest.approx(1.0)
  p, g = rng.random((6, 6)), rng.random((6, 6))
  expected = 1 - np.sum(p * g) ** 2 / (np.sum(p * p) * np.sum(g * g))
  assert decomposition.scale_invariant_error(p, g) == pytest.approx(expected)
  assert decomposition.pearson(2 * g + 1, g) == pytest.approx(1.0)
  assert decomposition.pearson(-g, g[..., None]) == pytest.approx(-1.0)
  assert decomposition.pearson(p, g) == pytest.approx(np.corrcoef(p.ravel(), g.ravel())[0, 1])


def test_decomposition_scores_resize_and_mask():
  rng = np.random.default_rng(7)
  illumination = np.tile(np.linspace(0.2, 1.0, 16), (16, 1))
  light_small = cv2.resize(illumination.astype(np.float32), (8, 8))[..., None] * 0.5
  albedo = rng.uniform(0.1, 1, (16, 16, 3))
  mask = np.ones((16, 16), bool)
  mask[:, :2] = False
  scores = decomposition.decomposition_scores([albedo * 2], [albedo], [light_small], [illumination], [mask])
  assert scores["reflectance_si"] == pytest.approx(0.0, abs=1e-6)
  assert scores["light_pearson"] > 0.99 and scores["light_si"] < 1e-3
  with pytest.raises(ValueError, match="frame counts differ"):
    decomposition.decomposition_scores([albedo], [], [light_small], [illumination])


def test_metrics_csv_columns_follow_the_paper(tmp_path):
  from delightmono_jax.eval import export
  path = tmp_path / "r.csv"
  export.write_metrics_csv(path, [dict(row="mean", **{n: i for i, n in enumerate(NAMES)}, num_frames=3)],
                           extra_columns=("num_frames",))
  header, row = path.read_text().splitlines()
  assert header == "row,abs_rel,sq_rel,rmse,rmse_log,a1,a2,a3,num_frames"
  assert row == "mean,0,1,2,3,4,5,6,3"
  assert not math.isnan(float(row.split(",")[1]))
