"""The diagnostics behind the accuracy study's settings and findings, on tiny data: what they measure holds. The
trainings and gradients run on the tiny stand-in networks (``models.build_networks`` patched): the diagnostics'
logic does not depend on the networks, and compiling the real ones' steps took minutes."""
import dataclasses
import pathlib

import cv2
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from benchmarks import ird_diagnostics, learnability, photometric_signal
from delightmono_jax import config, models
from delightmono_jax.data.synthetic import render_dataset
from delightmono_jax.ops import masks
from delightmono_jax.train import loss_terms
from tests.test_loss_choices import _only
from tests.test_train_fov_mask import _content
from tests.test_train_routing import PAPER_GROUP_TERMS
from tests.tiny_networks import build_tiny_networks


@pytest.fixture(scope="module")
def render(tmp_path_factory):
  return str(render_dataset(tmp_path_factory.mktemp("render") / "tiny", "tiny", seed=1, sequences=3, frames=8,
                            height=64, width=64, split_margin=2, shot_noise=0.0, read_noise=0.0))


@pytest.fixture
def tiny_networks_everywhere(monkeypatch):
  monkeypatch.setattr(models, "build_networks", build_tiny_networks)


def test_the_true_depth_explains_the_frames_better_than_a_flat_wall(render):
  for offset in (1, 2):
    truth, wall, gap = photometric_signal.signal(render, offset, 64, 64, count=4)["training mix"]
    assert 0 < truth < wall and gap == pytest.approx(100 * (wall - truth) / truth)


@pytest.mark.slow
def test_learnability_trains_each_network_against_the_other_s_ground_truth(render, tiny_networks_everywhere, capsys):
  for learn in ("depth", "pose"):
    learnability.main(["--learn", learn, "--data", render, "--steps", "2", "--every", "2", "--height", "64",
                       "--width", "64"])
  printed = capsys.readouterr().out
  assert "step 2: loss" in printed and "val abs_rel" in printed and "rotation error" in printed


@pytest.mark.slow
def test_ird_diagnostics_routes_each_term_to_its_groups_and_draws_the_panel(render, tiny_networks_everywhere, capsys):
  cfg = config.Config()
  cfg = dataclasses.replace(cfg, data=dataclasses.replace(cfg.data, height=32, width=32))
  variables = models.init_variables(models.build_networks(cfg.model), jax.random.key(0), 32, 32)
  capsys.readouterr()
  panel = pathlib.Path(render).parent / "panel.png"
  ird_diagnostics.diagnose(config.resolve(cfg), variables, render, "test", 2, str(panel), "init")
  printed = capsys.readouterr().out
  rows = {line.split("|")[1].strip(): [float(x) for x in line.split("|")[4:-1]]
          for line in printed.split("sigmoid head's bias")[0].splitlines()
          if line.startswith("| ") and not line.startswith(("| term", "| ---"))}
  assert set(rows) == {t for terms in PAPER_GROUP_TERMS.values() for t in terms}
  for term, norms in rows.items():
    reached = {g for g, n in zip(models.GROUPS, norms) if n > 0}
    assert reached == {g for g, terms in PAPER_GROUP_TERMS.items() if term in terms}, term
  bias_rows = {line.split("|")[1].strip(): [float(x) for x in line.split("|")[2:-1]]
               for line in printed.split("sigmoid head's bias")[1].splitlines()
               if line.startswith("| ") and not line.startswith(("| term", "| ---"))}
  assert set(bias_rows) == {*PAPER_GROUP_TERMS["depth"], "degradation (two_sided)"}
  assert all(len(row) == len(cfg.model.scales) and np.all(np.isfinite(row)) for row in bias_rows.values())
  assert bias_rows["degradation (two_sided)"] != bias_rows["degradation"]     # the other form is computed, not copied
  assert printed.count("  scale ") == len(cfg.model.scales)
  for mode in ("training mode", "running statistics"):
    assert f"clean disparity above the degraded frame's ({mode}" in printed
  assert "light field: theta" in printed and "Pearson correlation" in printed
  assert cv2.imread(str(panel)).shape == (2 * 32, 8 * 32, 3)     # 2 frames x 8 tiles


def test_disparity_scales_counts_saturated_pixels_and_the_spread_in_each_frame():
  frames = np.array([[1.0, 1.0, 0.25, 0.25], [1e-7, 1e-7, 1e-7, 1e-7], [np.nextafter(np.float32(1), 0)] * 4],
                    np.float32).reshape(3, 2, 2, 1)
  row = ird_diagnostics.disparity_scales({0: frames})[0]
  assert row["at_one"] == pytest.approx(2 / 12)          # just below 1.0 is not saturated
  assert row["below_1e-6"] == pytest.approx(4 / 12)
  assert row["spread"] == pytest.approx((0.375 / 0.625 + 0 + 0) / 3, rel=1e-5)   # [1, 1, .25, .25]: std .375
  assert (row["min"], row["max"]) == (pytest.approx(1e-7), 1.0)


def test_the_clean_above_degraded_fraction_reads_l_dg_s_target():
  clean, degraded = np.array([0.2, 0.6, 0.6, 0.9]), np.array([0.5, 0.5, 0.5, 0.5])
  outputs = {"disps": {0: clean}, "disps_degraded": {0: degraded}}
  assert ird_diagnostics.clean_above_degraded(outputs) == {0: 0.75}
  assert ird_diagnostics.clean_above_degraded({**outputs, "disps_dg_clean": {0: 1 - clean}}) == {0: 0.25}


def test_head_biases_finds_the_bias_of_each_scale_s_sigmoid_head():
  cfg = config.Config()
  tiny = models.init_variables(build_tiny_networks(cfg.model), jax.random.key(0), 32, 32)["depth"]["params"]
  assert ird_diagnostics.head_biases(tiny, (0, 1, 2, 3))[2] is tiny["disp_2"]["bias"]
  resnet = jax.eval_shape(lambda: models.init_variables(models.build_networks(cfg.model), jax.random.key(0), 64, 64))
  decoder = resnet["depth"]["params"]["decoder"]
  found = ird_diagnostics.head_biases(resnet["depth"]["params"], (0, 1, 2, 3))
  assert all(found[s] is decoder[f"dispconv_{s}"]["conv"]["bias"] for s in (0, 1, 2, 3))
  assert ird_diagnostics.head_biases(resnet["depth"]["params"], (0, 4)) == [found[0], None]


def test_l_dg_pushes_a_shared_head_bias_up_one_sided_and_down_two_sided():
  """The signs the bias table shows (RESULTS.md), through the project's ``L_dg``: where the clean disparity exceeds
  the degraded frame's, the one-sided term's gradient on a bias shared by both passes is the negative mean slope of
  the degraded sigmoid (descent raises both towards 1); the two-sided term's adds the clean sigmoid's slope, which
  below 0.5 is the larger (descent lowers both towards 0)."""
  batch, outputs, _ = _content()
  rng = np.random.default_rng(1)
  clean = {s: jnp.asarray(rng.uniform(-3.0, -1.0, d.shape), jnp.float32) for s, d in outputs["disps"].items()}
  degraded = {s: z - 0.5 for s, z in clean.items()}

  def bias_gradient(form):
    def loss(bias):
      shifted = {"disps": {s: jax.nn.sigmoid(z + bias) for s, z in clean.items()},
                 "disps_degraded": {s: jax.nn.sigmoid(z + bias) for s, z in degraded.items()}}
      terms = loss_terms.compute_terms({**jax.tree.map(jnp.asarray, outputs), **shifted},
                                       jax.tree.map(jnp.asarray, batch), _only("degradation", degradation_form=form),
                                       jax.random.PRNGKey(0))
      return terms["degradation"]
    return float(jax.grad(loss)(0.0))

  slope = lambda z: jax.nn.sigmoid(z) * (1 - jax.nn.sigmoid(z))
  fov = masks.field_of_view({k: jnp.asarray(v) for k, v in batch.items()})
  def mean_slope(logits):
    return np.mean([float(masks.masked_mean(slope(z), masks.shrink(fov, 2**s))) for s, z in logits.items()])
  one, two = bias_gradient("one_sided"), bias_gradient("two_sided")
  assert one == pytest.approx(-mean_slope(degraded), rel=1e-4) and one < 0
  assert two == pytest.approx(mean_slope(clean) - mean_slope(degraded), rel=1e-4) and two > 0


def test_a_sigmoid_at_exactly_one_passes_no_gradient_and_one_near_zero_still_does():
  """What the report's 'at 1' column rests on: d sigmoid / dx is computed as s (1 - s) in float32."""
  saturated = jnp.float32(20.0)
  assert jax.nn.sigmoid(saturated) == 1.0 and jax.grad(jax.nn.sigmoid)(saturated) == 0.0
  assert jax.grad(jax.nn.sigmoid)(-saturated) > 0


def test_pytorch_s_sigmoid_passes_no_gradient_at_exactly_one_either():
  """The claim of RESULTS.md's diagnosis that a PyTorch depth head would be stuck the same way."""
  torch = pytest.importorskip("torch")
  logits = torch.tensor([20.0, -20.0], requires_grad=True)
  torch.sigmoid(logits).sum().backward()
  assert torch.sigmoid(logits)[0].item() == 1.0 and logits.grad[0].item() == 0.0 and logits.grad[1].item() > 0
