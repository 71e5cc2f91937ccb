"""The choices the paper leaves open (docs/open_choices.md), each a config field: every alternative reaches its
term as defined, and the defaults are the behaviour earlier checkpoints were trained and fingerprinted with."""
import dataclasses
import hashlib
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from delightmono_jax import config as config_lib
from delightmono_jax.eval import inference
from delightmono_jax.ops import illumination, losses, masks, metrics
from delightmono_jax.train import loss_terms
from tests import train_fixtures
from tests.test_train_fov_mask import SCALES, _cfg, _content, _terms

B, H, W = 2, 24, 32


def _only(term, **choices):
  """The config with ``term`` the only enabled term (the others would cost time and change nothing here)."""
  return _cfg(**{f"use_{t}": t == term for t in loss_terms.TERMS}, **choices)


def _with_finest(outputs, scale):
  """``outputs`` whose finest disparity is scale ``scale``'s, upsampled as the terms upsample it."""
  disps = dict(outputs["disps"])
  disps[0] = np.asarray(jax.image.resize(jnp.asarray(disps[scale]), (B, H, W, 1), "linear", antialias=False))
  return {**outputs, "disps": disps}


def test_reconstruction_over_all_scales_is_the_mean_of_each_scale_s_reconstruction():
  batch, outputs, degraded = _content()
  finest = [_terms(_with_finest(outputs, s), batch, _only("reconstruction"), degraded)["reconstruction"]
            for s in SCALES]
  assert len(set(np.round(finest, 6))) == len(SCALES)     # the scales' depths differ, and so do their terms
  every = _terms(outputs, batch, _only("reconstruction", reconstruction_scales="all"), degraded)["reconstruction"]
  np.testing.assert_allclose(every, np.mean(finest), rtol=1e-5)


def test_degradation_scales_and_form():
  batch, outputs, degraded = _content()
  per_scale = [np.abs(outputs["disps"][s] - degraded[s]).mean() for s in SCALES]
  np.testing.assert_allclose(_terms(outputs, batch, _only("degradation"), degraded)["degradation"],
                             np.mean(per_scale), rtol=1e-5)
  np.testing.assert_allclose(_terms(outputs, batch, _only("degradation", degradation_scales="finest"),
                                    degraded)["degradation"], per_scale[0], rtol=1e-5)

  def clean_gradient(form):
    cfg = _only("degradation", degradation_form=form)
    def loss(clean):
      terms = loss_terms.compute_terms({**jax.tree.map(jnp.asarray, outputs), "disps": clean,
                                        "disps_degraded": jax.tree.map(jnp.asarray, degraded)},
                                       jax.tree.map(jnp.asarray, batch), cfg, jax.random.PRNGKey(0))
      return terms["degradation"]
    return jax.grad(loss)(jax.tree.map(jnp.asarray, outputs["disps"]))

  one, two = clean_gradient("one_sided"), clean_gradient("two_sided")
  assert all(float(jnp.abs(g).max()) == 0.0 for g in one.values())   # the clean disparity is only the target
  assert all(float(jnp.abs(g).max()) > 0.0 for g in two.values())


def test_with_joint_statistics_the_target_of_l_dg_is_the_clean_half_of_the_shared_pass():
  batch, outputs, degraded = _content()
  shared = {s: np.clip(d + 0.1, 0.0, 1.0) for s, d in outputs["disps"].items()}
  cfg = _only("degradation", degradation_statistics="joint")
  joint = _terms({**outputs, "disps_dg_clean": shared}, batch, cfg, degraded)["degradation"]
  np.testing.assert_allclose(joint, np.mean([np.abs(shared[s] - degraded[s]).mean() for s in SCALES]), rtol=1e-5)
  assert abs(joint - _terms(outputs, batch, cfg, degraded)["degradation"]) > 1e-3


def test_the_degradation_warm_up_is_zero_then_a_linear_ramp_to_the_weight():
  cfg = config_lib.LossConfig(w_degradation=2.0, degradation_start_step=10, degradation_ramp_steps=4)
  weights = [float(loss_terms.weight(cfg, "degradation", jnp.asarray(s))) for s in (0, 9, 10, 11, 13, 500)]
  np.testing.assert_allclose(weights, [0.0, 0.0, 0.5, 1.0, 2.0, 2.0])
  at_once = dataclasses.replace(cfg, degradation_ramp_steps=0)
  np.testing.assert_allclose([float(loss_terms.weight(at_once, "degradation", jnp.asarray(s))) for s in (9, 10)],
                             [0.0, 2.0])
  # without a step (evaluation, the per-term diagnostics) the full weight; other terms never warm up
  assert loss_terms.weight(cfg, "degradation") == 2.0 and loss_terms.weight(cfg, "ratio", jnp.asarray(0)) == 1.0
  terms = {"degradation": jnp.asarray(3.0), "ratio": jnp.asarray(5.0)}
  np.testing.assert_allclose(float(loss_terms.weighted_sum(terms, cfg, terms, jnp.asarray(10))), 0.5 * 3 + 5)


def test_raw_attenuation_and_the_ratio_s_grey_image_reach_their_terms():
  batch, outputs, degraded = _content()
  target = jnp.asarray(batch["images"][:, 0])
  _, depth0 = metrics.disp_to_depth(jnp.asarray(outputs["disps"][0]), 0.1, 100.0)
  ones = jnp.ones((B, H, W, 1))
  recon = illumination.ird_compose(jnp.asarray(outputs["reflectance"][0]), jnp.asarray(outputs["light"]), depth0, 0.2,
                                   -1.0, ones, normalise=False)
  expected = masks.masked_mean(losses.photometric_error(recon, target, 0.85), masks.inside_windows(ones))
  raw = _terms(outputs, batch, _only("reconstruction", attenuation_depth="raw"), degraded)["reconstruction"]
  np.testing.assert_allclose(raw, float(expected), rtol=1e-5)
  assert abs(raw - _terms(outputs, batch, _only("reconstruction"), degraded)["reconstruction"]) > 1e-4
  for grey in ("mean", "luma", "max"):
    expected = jnp.mean(jnp.abs(illumination.percentile_ratio(target, mask=ones, grey=grey)
                                - illumination.percentile_ratio(jnp.asarray(outputs["light"]), mask=ones)))
    np.testing.assert_allclose(_terms(outputs, batch, _only("ratio", ratio_image=grey), degraded)["ratio"],
                               float(expected), rtol=1e-5)


def test_the_model_s_light_units_and_centre_range_reach_the_light_field():
  cfg, networks, variables = train_fixtures.tiny_setup()
  images = np.random.default_rng(0).uniform(size=(2, train_fixtures.H, train_fixtures.W, 3)).astype(np.float32)
  raw = networks.illumination.apply(variables["illumination"], images, train=False)
  for units, center_range in (("width", 1.0), ("diagonal", 1.0), ("height", 2.0)):
    model = dataclasses.replace(cfg.model, light_units=units, center_range=center_range)
    light = inference.inference_fn(networks, model, outputs=("illumination",))(variables, images)["light"]
    theta, center = illumination.light_params(raw, center_range)
    np.testing.assert_allclose(np.asarray(light), np.asarray(
        illumination.light_field(theta, center, *images.shape[1:3], units)), rtol=1e-6)


def test_the_defaults_keep_earlier_checkpoints_fingerprints_and_configs():
  cfg = config_lib.Config()
  later = ("center_range", "light_units", "depth_backbone", "vit")   # the model section before these fields existed
  earlier_model = {k: v for k, v in dataclasses.asdict(config_lib.resolve(cfg).model).items() if k not in later}
  earlier = hashlib.sha256(json.dumps(earlier_model, sort_keys=True).encode()).hexdigest()[:16]
  assert config_lib.model_fingerprint(cfg) == earlier == "16e1711654bd26ca"   # as before the ViT fields
  for change in ({"light_units": "diagonal"}, {"center_range": 1.5}, {"depth_backbone": "vit"}):
    assert config_lib.model_fingerprint(dataclasses.replace(cfg, model=dataclasses.replace(cfg.model, **change))) \
        != earlier
  old = config_lib.to_dict(cfg)   # an earlier config.json: center_range in the loss section
  old["loss"]["center_range"] = old["model"].pop("center_range") + 1.0
  assert config_lib.from_dict(old).model.center_range == 2.0


@pytest.mark.parametrize("key, value", [("loss.degradation_form", "both"), ("loss.ratio_image", "hsv"),
                                        ("model.light_units", "mm"), ("loss.attenuation_depth", "log"),
                                        ("loss.reconstruction_scales", "coarsest"), ("loss.degradation_scales", "2"),
                                        ("loss.degradation_statistics", "shared"),
                                        ("loss.degradation_start_step", -1)])
def test_an_unknown_choice_is_refused_naming_the_field(key, value):
  with pytest.raises(ValueError, match=key.replace(".", r"\.")):
    config_lib.load_config("tiny", [f"{key}={value}"])
