"""The diagnostics behind the accuracy study's settings and findings, on tiny data: what they measure holds."""
import cv2
import pytest

from benchmarks import ird_diagnostics, learnability, photometric_signal
from delightmono_jax import cli
from delightmono_jax.data.synthetic import render_dataset
from delightmono_jax.models import GROUPS
from tests import data_trees
from tests.test_train_routing import PAPER_GROUP_TERMS


@pytest.fixture(scope="module")
def render(tmp_path_factory):
  return str(render_dataset(tmp_path_factory.mktemp("render") / "tiny", "tiny", seed=1, sequences=3, frames=8,
                            height=64, width=64, split_margin=2, shot_noise=0.0, read_noise=0.0))


def test_the_true_depth_explains_the_frames_better_than_a_flat_wall(render):
  for offset in (1, 2):
    truth, wall, gap = photometric_signal.signal(render, offset, 64, 64, count=4)["training mix"]
    assert 0 < truth < wall and gap == pytest.approx(100 * (wall - truth) / truth)


@pytest.mark.slow
def test_learnability_trains_each_network_against_the_other_s_ground_truth(render, capsys):
  for learn in ("depth", "pose"):
    learnability.main(["--learn", learn, "--data", render, "--steps", "2", "--every", "2", "--height", "64",
                       "--width", "64"])
  printed = capsys.readouterr().out
  assert "step 2: loss" in printed and "val abs_rel" in printed and "rotation error" in printed


@pytest.mark.slow
def test_ird_diagnostics_routes_each_term_to_its_groups_and_draws_the_panel(tmp_path, capsys):
  data = data_trees.make_synthetic(str(tmp_path / "data"), sequences=2, frames=8, height=32, width=32)
  workdir = str(tmp_path / "run")
  assert cli.main(["train", "--config", "delightmono_r18", "--data", data, "--workdir", workdir, "data.height=32",
                   "data.width=32", "train.batch_size=2", "train.max_steps=2", "train.checkpoint_every=2",
                   "train.val_max_batches=1", "train.evaluate_test=false", "train.image_every=0"]) == 0
  capsys.readouterr()
  panel = tmp_path / "panel.png"
  ird_diagnostics.main(["--checkpoint", workdir, "--data", data, "--frames", "2", "--out", str(panel)])
  printed = capsys.readouterr().out
  rows = {line.split("|")[1].strip(): [float(x) for x in line.split("|")[4:-1]]
          for line in printed.splitlines() if line.startswith("| ") and not line.startswith(("| term", "| ---"))}
  assert set(rows) == {t for terms in PAPER_GROUP_TERMS.values() for t in terms}
  for term, norms in rows.items():
    reached = {g for g, n in zip(GROUPS, norms) if n > 0}
    assert reached == {g for g, terms in PAPER_GROUP_TERMS.items() if term in terms}, term
  assert "light field: theta" in printed and "Pearson correlation" in printed
  assert cv2.imread(str(panel)).shape == (2 * 32, 8 * 32, 3)     # 2 frames x 8 tiles
