"""SCI (the paper's Table 1 baseline): the network's defining properties, its loss against an independent numpy
reference, its training, and the enhancer file."""
import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from delightmono_jax import cli, config
from delightmono_jax.data import build_dataset, enhance
from delightmono_jax.models import sci
from delightmono_jax.ops import sci_loss
from delightmono_jax.train.enhancer import estimator_variables, train_sci
from delightmono_jax.weights import enhancer_file
from tests.data_trees import make_synthetic


def smoothness_reference(v, x, sigma=10.0):
  """Every neighbour of a pixel in its 5x5 window, one by one (24 terms), with loops over offsets."""
  m = np.array([[0.257, -0.148, 0.439], [0.564, -0.291, -0.368], [0.098, 0.439, -0.071]])
  y = v @ m + np.array([16.0, 128.0, 128.0]) / 255.0
  h, w = v.shape[-3:-1]
  total = 0.0
  for dy in range(-2, 3):
    for dx in range(-2, 3):
      if dy == dx == 0:
        continue
      rows, cols = slice(max(-dy, 0), h - max(dy, 0)), slice(max(-dx, 0), w - max(dx, 0))
      rows2, cols2 = slice(max(dy, 0), h - max(-dy, 0)), slice(max(dx, 0), w - max(-dx, 0))
      weight = np.exp(-np.sum((y[..., rows2, cols2, :] - y[..., rows, cols, :]) ** 2, -1) / (2 * sigma ** 2))
      total += np.mean(weight * np.sum(np.abs(x[..., rows2, cols2, :] - x[..., rows, cols, :]), -1))
  return total


def test_smoothness_matches_the_24_neighbour_reference():
  rng = np.random.default_rng(0)
  v, x = rng.random((2, 9, 11, 3)), rng.random((2, 9, 11, 3))
  smoothness = jax.jit(sci_loss.smoothness, static_argnums=2)
  for sigma in (10.0, 0.1):   # SCI's, and one where the colour weights matter
    np.testing.assert_allclose(smoothness(jnp.asarray(v, jnp.float32), jnp.asarray(x, jnp.float32), sigma),
                               smoothness_reference(v, x, sigma), rtol=1e-5)
  assert float(smoothness(jnp.asarray(v, jnp.float32), jnp.full((2, 9, 11, 3), 0.4), 10.0)) == 0.0


def test_the_illumination_is_at_least_the_input_so_enhancement_only_brightens():
  variables = sci.init_sci(0, 16, 20)
  y = jax.random.uniform(jax.random.key(1), (3, 16, 20, 3)) * 0.5
  estimator = estimator_variables(variables)
  x = jax.jit(lambda v, y: sci.IlluminationEstimator().apply(v, y, train=False))(estimator, y)
  assert bool(jnp.all(x >= y)) and bool(jnp.all(x <= 1.0))
  out = jax.jit(sci.enhance)(estimator, y)
  assert bool(jnp.all(out >= y - 1e-6)) and bool(jnp.all(out <= 1.0))
  inputs, illuminations = jax.jit(lambda v, y: sci.SCI(stages=2).apply(v, y, train=False))(variables, y)
  assert inputs.shape == illuminations.shape == (2, 3, 16, 20, 3)
  np.testing.assert_array_equal(inputs[0], y)                     # stage 1 sees the image itself


@pytest.fixture(scope="module")
def dark_data(tmp_path_factory):
  return make_synthetic(str(tmp_path_factory.mktemp("sci") / "data"), sequences=2, frames=8, height=32, width=32)


def test_training_lowers_the_loss_and_the_file_round_trips(dark_data, tmp_path):
  dataset = build_dataset("synthetic", dark_data, "train", 32, 32, frame_offsets=(0,), ground_truth=False)
  variables, losses = train_sci(dataset, steps=40, batch_size=2, seed=0, progress=False)
  assert np.mean(losses[-5:]) < 0.8 * np.mean(losses[:5])
  path = tmp_path / "sci.npz"
  enhancer_file.save(path, variables, {"steps": 40})
  loaded, meta = enhancer_file.load(path)
  assert meta["steps"] == 40 and meta["format"] == enhancer_file.FORMAT
  jax.tree_util.tree_map(np.testing.assert_array_equal, loaded, jax.device_get(variables))
  cfg = dataclasses.replace(config.DataConfig(), enhance="sci", sci_weights=str(path))
  frames = (np.random.default_rng(0).random((2, 32, 32, 3)) * 120).astype(np.uint8)
  expected = np.round(np.asarray(jax.jit(sci.enhance)(variables, frames / 255.0)) * 255).astype(np.uint8)
  assert np.abs(enhance.from_config(cfg)(frames).astype(int) - expected).max() <= 1
  np.savez(tmp_path / "other.npz", a=np.zeros(3))
  with pytest.raises(ValueError, match="not written by `delightmono train-enhancer`"):
    enhancer_file.load(tmp_path / "other.npz")
  with pytest.raises(FileNotFoundError, match="train-enhancer"):
    enhancer_file.load(tmp_path / "missing.npz")


def test_train_enhancer_cli_writes_once_and_names_what_it_refuses(dark_data, tmp_path, capsys):
  out = tmp_path / "sci.npz"
  argv = ["train-enhancer", "--method", "sci", "--data", dark_data, "--out", str(out), "--height", "32", "--width",
          "32", "--steps", "3", "--batch-size", "2"]
  assert cli.main(argv) == 0
  assert enhancer_file.load(out)[1]["steps"] == 3
  assert cli.main(argv) == 2
  assert "exists" in capsys.readouterr().err
  assert cli.main(["train-enhancer", "--method", "lime", "--data", dark_data, "--out", str(tmp_path / "l.npz")]) == 2
  assert "no parameters to learn" in capsys.readouterr().err
