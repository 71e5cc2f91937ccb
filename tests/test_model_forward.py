"""The one forward of ``models.delightmono``: it computes what ``Needs`` asks for and nothing else, the training
needs follow the enabled terms, and the degraded pass is the depth net on the degraded image, without gradient."""
import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from delightmono_jax.models import delightmono
from delightmono_jax.ops import illumination, metrics
from delightmono_jax.ops.images import to_float
from tests import train_fixtures

BASELINE_OFF = dict(use_pe_reflectance=False, use_degradation=False, use_reconstruction=False, use_ratio=False)


def test_training_needs_follow_the_enabled_terms():
  full = delightmono.Needs.for_training(train_fixtures.tiny_config())
  assert (full.pose_offsets, full.reflectance, full.light) == ((0, -1, 1), "all", True)
  assert full.degradation is not None
  baseline = delightmono.Needs.for_training(train_fixtures.tiny_config(**BASELINE_OFF))
  assert (baseline.reflectance, baseline.light, baseline.degradation) == ("none", False, None)
  reconstruction_only = delightmono.Needs.for_training(train_fixtures.tiny_config(**{**BASELINE_OFF,
                                                                                    "use_reconstruction": True}))
  assert (reconstruction_only.reflectance, reconstruction_only.light) == ("target", True)
  cfg = train_fixtures.tiny_config()
  ground_truth = dataclasses.replace(cfg, train=dataclasses.replace(cfg.train, pose_source="ground_truth"))
  assert delightmono.Needs.for_training(ground_truth).pose_offsets == ()


def test_needs_refuse_what_cannot_be_computed():
  with pytest.raises(ValueError, match="degradation needs depth and light"):
    delightmono.Needs(light=False, degradation=delightmono.Degradation(0.2, -1.0, True))
  with pytest.raises(ValueError, match="reflectance='sources'"):
    delightmono.Needs(reflectance="sources")


def test_forward_computes_only_what_is_asked():
  cfg, networks, variables = train_fixtures.tiny_setup()
  frames = train_fixtures.random_batch(batch_size=2)["images_aug"]
  keys = {needs: set(delightmono.forward(networks, cfg.model, variables, frames, False, needs)[0])
          for needs in (delightmono.Needs(), delightmono.Needs(depth=False, light=True),
                        delightmono.Needs(depth=False, pose_offsets=(0, -1, 1)),
                        delightmono.Needs.for_training(cfg))}
  assert list(keys.values()) == [{"disps"}, {"light", "theta", "center"}, {"T"},
                                 {"disps", "T", "reflectance", "light", "theta", "center", "degraded",
                                  "disps_degraded"}]


def test_the_degraded_pass_is_the_depth_net_on_the_degraded_image_and_carries_no_gradient():
  cfg, networks, variables = train_fixtures.tiny_setup()
  frames = train_fixtures.random_batch(batch_size=2)["images_aug"]
  needs = delightmono.Needs.for_training(cfg)
  outputs, _ = delightmono.forward(networks, cfg.model, variables, frames, False, needs)
  depth = metrics.full_resolution_depth(outputs["disps"][0], cfg.model.min_depth, cfg.model.max_depth,
                                        *frames.shape[2:4])
  expected = illumination.degrade(to_float(frames)[:, 0], outputs["light"], depth, cfg.loss.beta,
                                  cfg.loss.attenuation_sign, jnp.ones_like(depth), True)
  np.testing.assert_allclose(outputs["degraded"], expected, rtol=1e-6, atol=1e-7)
  again = networks.depth.apply(variables["depth"], outputs["degraded"], train=False)
  for s in cfg.model.scales:
    np.testing.assert_allclose(outputs["disps_degraded"][s], again[s], rtol=1e-5, atol=1e-6)

  def degraded_sum(illumination_params):
    changed = {**variables, "illumination": {**variables["illumination"], "params": illumination_params}}
    return jnp.sum(delightmono.forward(networks, cfg.model, changed, frames, False, needs)[0]["degraded"])

  grads = jax.grad(degraded_sum)(variables["illumination"]["params"])
  assert all(float(jnp.abs(g).max()) == 0.0 for g in jax.tree.leaves(grads))


def test_joint_statistics_normalise_the_clean_target_and_the_degraded_frames_together():
  cfg, networks, variables = train_fixtures.tiny_setup(degradation_statistics="joint")
  separate_cfg = train_fixtures.tiny_config()
  assert "batch_stats" in variables["depth"]
  frames = train_fixtures.random_batch(batch_size=2)["images_aug"]
  needs = delightmono.Needs.for_training(cfg)
  assert needs.degradation.statistics == "joint"
  outputs, stats = delightmono.forward(networks, cfg.model, variables, frames, True, needs)
  both = jnp.concatenate([to_float(frames)[:, 0], outputs["degraded"]])
  expected, _ = networks.depth.apply(variables["depth"], both, train=True, mutable=["batch_stats"])
  for s in cfg.model.scales:
    np.testing.assert_allclose(outputs["disps_dg_clean"][s], expected[s][:2], rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(outputs["disps_degraded"][s], expected[s][2:], rtol=1e-5, atol=1e-6)

  separate, separate_stats = delightmono.forward(networks, cfg.model, variables, frames, True,
                                                 delightmono.Needs.for_training(separate_cfg))
  assert "disps_dg_clean" not in separate
  np.testing.assert_allclose(separate["degraded"], outputs["degraded"], rtol=1e-6)
  # each pass normalised by its own batch: the degraded disparities differ, and so does the clean target
  assert float(jnp.abs(separate["disps_degraded"][0] - outputs["disps_degraded"][0]).max()) > 1e-3
  assert float(jnp.abs(outputs["disps"][0] - outputs["disps_dg_clean"][0]).max()) > 1e-3
  # the running statistics still describe the clean frames alone
  jax.tree.map(lambda a, b: np.testing.assert_allclose(a, b, rtol=1e-6), stats["depth"], separate_stats["depth"])

  inference, _ = delightmono.forward(networks, cfg.model, variables, frames, False, needs)
  for s in cfg.model.scales:   # with the running statistics the batch's make-up does not matter
    np.testing.assert_allclose(inference["disps_dg_clean"][s], inference["disps"][s], rtol=1e-5, atol=1e-6)
