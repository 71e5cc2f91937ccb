"""The diagnostics behind the accuracy study's settings, on a tiny noise-free render: what they measure holds."""
import pytest

from benchmarks import learnability, photometric_signal
from delightmono_jax.data.synthetic import render_dataset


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
