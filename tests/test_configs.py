"""Every experiment is one config file; each ablation row switches exactly the term it names."""
import pathlib

import pytest

from delightmono_jax import cli, config_files
from delightmono_jax import config as config_lib
from delightmono_jax.train.loss_terms import enabled_terms

CONFIGS = pathlib.Path(__file__).resolve().parent.parent / "configs"
FULL = ("pe_image", "smoothness", "pe_reflectance", "degradation", "reconstruction", "ratio")


@pytest.mark.parametrize("name, terms", [
    ("delightmono_r18", FULL),
    ("monodepth2_r18", ("pe_image", "smoothness")),
    ("ablation_no_pe_reflectance", ("pe_image", "smoothness", "degradation", "reconstruction", "ratio")),
    ("ablation_no_degradation", ("pe_image", "smoothness", "pe_reflectance", "reconstruction", "ratio")),
    ("ablation_no_reconstruction", ("pe_image", "smoothness", "pe_reflectance", "degradation", "ratio")),
    ("ablation_no_ratio", ("pe_image", "smoothness", "pe_reflectance", "degradation", "reconstruction")),
    ("quickstart", FULL),
    ("tiny", FULL),
])
def test_config_switches_exactly_its_terms(name, terms):
  cfg = config_lib.load_config(str(CONFIGS / f"{name}.py"))
  assert enabled_terms(cfg.loss) == terms
  assert cfg.name == name


def test_ablations_differ_from_the_full_model_only_in_their_switch():
  full = config_lib.to_dict(config_lib.load_config(str(CONFIGS / "delightmono_r18.py")))
  for path in CONFIGS.glob("ablation_*.py"):
    cfg = config_lib.to_dict(config_lib.load_config(str(path)))
    diff = {k for k in full["loss"] if full["loss"][k] != cfg["loss"][k]}
    assert len(diff) == 1 and diff.pop().startswith("use_"), path.name
    assert {k: v for k, v in cfg.items() if k not in ("loss", "name")} == \
        {k: v for k, v in full.items() if k not in ("loss", "name")}


@pytest.mark.parametrize("method", ["clahe", "lime", "sci"])
def test_enhancement_rows_are_the_baseline_with_one_switch(method):
  """The paper's Table 1 rows: Monodepth2 with data.enhance (and that method's own parameters) changed, nothing else."""
  base = config_lib.to_dict(config_lib.load_config(str(CONFIGS / "monodepth2_r18.py")))
  cfg = config_lib.to_dict(config_lib.load_config(str(CONFIGS / f"enhance_{method}.py")))
  assert cfg["data"]["enhance"] == method
  changed = {k for k in base["data"] if base["data"][k] != cfg["data"][k]}
  assert changed <= {"enhance"} | {k for k in base["data"] if k.startswith(f"{method}_")}
  assert {k: v for k, v in cfg.items() if k not in ("data", "name")} == \
      {k: v for k, v in base.items() if k not in ("data", "name")}


def test_the_paper_s_file_states_the_defaults_and_the_others_start_from_it():
  """delightmono_r18.py spells out the paper's values; they are the defaults of config.py, so that results recorded
  with either are the same experiment. Every other shipped config is built on it (config.from_file)."""
  assert config_lib.from_file("delightmono_r18") == config_lib.Config(name="delightmono_r18")
  for path in CONFIGS.glob("*.py"):
    if path.stem not in ("__init__", "delightmono_r18"):
      base = {"enhance": "monodepth2_r18", "monodepth2_vitb": "delightmono_vitb"}.get(
          path.stem.split("_")[0] if path.stem.startswith("enhance_") else path.stem, "delightmono_r18")
      assert f'config.from_file("{base}")' in path.read_text(), path.name
  unresolved = config_lib.from_file("quickstart")
  assert unresolved.model.max_depth == 0.0 and config_lib.load_config("quickstart").model.max_depth == 100.0


def test_the_vit_b_configs_change_only_the_depth_net_of_their_resnet_pairs():
  for vit, resnet in (("delightmono_vitb", "delightmono_r18"), ("monodepth2_vitb", "monodepth2_r18")):
    a, b = config_lib.to_dict(config_lib.load_config(vit)), config_lib.to_dict(config_lib.load_config(resnet))
    assert {k: v for k, v in a.items() if k not in ("model", "name")} == \
        {k: v for k, v in b.items() if k not in ("model", "name")}
    assert {k for k in a["model"] if a["model"][k] != b["model"][k]} == {"depth_backbone", "vit"}
    assert a["model"]["depth_backbone"] == "vit" and a["model"]["vit"]["finetune"] == "lora"
    vit_cfg = a["model"]["vit"]
    assert (vit_cfg["dim"], vit_cfg["lora_rank"], vit_cfg["dpt_features"]) == (768, 4, 128)


def test_paper_defaults():
  cfg = config_lib.load_config(str(CONFIGS / "delightmono_r18.py"))
  assert (cfg.optim.learning_rate, cfg.optim.b1, cfg.optim.b2, cfg.optim.decay_factor) == (1e-4, 0.9, 0.99, 0.3)
  assert (cfg.optim.decay_every_epochs, cfg.train.epochs, cfg.train.batch_size) == (10, 30, 12)
  assert (cfg.data.height, cfg.data.width, cfg.data.frame_offsets) == (256, 320, (0, -1, 1))


def test_overrides_are_typed_and_unknown_keys_are_named():
  cfg = config_lib.load_config(str(CONFIGS / "tiny.py"), ["loss.beta=0.3", "train.max_steps=7", "model.dtype=bfloat16",
                                                         "loss.use_ratio=false", "data.frame_offsets=[0,-2,2]"])
  assert (cfg.loss.beta, cfg.train.max_steps, cfg.model.dtype, cfg.loss.use_ratio) == (0.3, 7, "bfloat16", False)
  assert cfg.data.frame_offsets == (0, -2, 2)
  with pytest.raises(ValueError, match="LossConfig has no field 'betta'"):
    config_lib.load_config(str(CONFIGS / "tiny.py"), ["loss.betta=0.3"])
  with pytest.raises(ValueError, match="expected int"):
    config_lib.load_config(str(CONFIGS / "tiny.py"), ["train.max_steps=many"])
  with pytest.raises(FileNotFoundError, match="'configs/nope.py' does not exist, and no shipped config"):
    config_lib.load_config("configs/nope.py")


def test_config_round_trips_through_its_dict_and_fingerprint_tracks_the_model():
  cfg = config_lib.load_config(str(CONFIGS / "delightmono_r18.py"))
  assert config_lib.from_dict(config_lib.to_dict(cfg)) == cfg
  other = config_lib.apply_overrides(cfg, ["model.pose_scale=0.001"])
  assert config_lib.model_fingerprint(other) != config_lib.model_fingerprint(cfg)
  assert config_lib.model_fingerprint(config_lib.apply_overrides(cfg, ["loss.beta=0.5"])) == \
      config_lib.model_fingerprint(cfg)


def test_every_config_file_is_shipped_and_loads_by_name(tmp_path, monkeypatch):
  monkeypatch.chdir(tmp_path)   # outside the checkout: a name cannot be a relative path here
  files = sorted(p.stem for p in CONFIGS.glob("*.py") if p.stem != "__init__")
  assert list(config_files.shipped()) == files
  for name in files:
    assert config_lib.load_config(name) == config_lib.load_config(str(CONFIGS / f"{name}.py"))
  assert config_lib.load_config("tiny.py", ["train.max_steps=3"]).train.max_steps == 3


def test_a_file_of_that_name_wins_over_the_shipped_config(tmp_path, monkeypatch):
  monkeypatch.chdir(tmp_path)
  (tmp_path / "tiny.py").write_text("from delightmono_jax import config\n\n\n"
                                    "def get_config():\n  return config.Config(name='mine')\n")
  assert config_lib.load_config("tiny.py").name == "mine"
  assert config_lib.load_config("tiny").name == "tiny"


def test_configs_lists_each_shipped_config_on_one_line(capsys):
  assert cli.main(["configs"]) == 0
  lines = capsys.readouterr().out.splitlines()
  assert [line.split()[0] for line in lines] == list(config_files.shipped())
  quickstart = next(line for line in lines if line.startswith("quickstart "))
  assert "the full DeLightMono model on the built-in synthetic endoscope" in quickstart
  assert "ending with the test evaluation." in quickstart   # the docstring's whole first paragraph


def test_an_unknown_config_name_is_one_line_naming_the_shipped_ones(capsys, tmp_path, monkeypatch):
  monkeypatch.chdir(tmp_path)
  assert cli.main(["train", "--config", "quickstrat"]) == 2
  err = capsys.readouterr().err.strip()
  assert err.startswith("delightmono train: error: config file 'quickstrat' does not exist") and "\n" not in err
  assert "shipped: ablation_no_degradation, " in err and "quickstart, tiny;" in err
