"""The ViT depth net (``model.depth_backbone = "vit"``): DepthNet's outputs, the fine-tuning modes (adapters start at
zero, frozen leaves stay), Depth Anything import, and a tiny ViT config that trains and resumes exactly."""
import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from delightmono_jax import cli, config, models
from delightmono_jax.models.vit_depth_net import ViTDepthNet
from delightmono_jax.train import loop
from delightmono_jax.train.optimizer import fixed_leaves, make_optimizer
from delightmono_jax.weights import depth_anything as da, load_variables
from tests import data_trees
from tests.tiny_networks import tiny_networks

TINY_VIT = config.ViTConfig(dim=32, blocks=4, heads=2, patch_size=14, pretrain_grid=4, feature_blocks=(0, 1, 1, 3),
                            dpt_features=16, dpt_channels=(8, 16, 24, 32), lora_rank=2)
SIZE = 64


def _images(batch=2, seed=0):
  return jnp.asarray(np.random.default_rng(seed).uniform(size=(batch, SIZE, SIZE, 3)), jnp.float32)


def _model_cfg(finetune="lora"):
  return config.ModelConfig(depth_backbone="vit", vit=dataclasses.replace(TINY_VIT, finetune=finetune))


def test_vit_depth_net_gives_depth_net_outputs_and_is_built_from_the_config():
  net = models.build_networks(_model_cfg()).depth
  assert isinstance(net, ViTDepthNet)
  variables = net.init(jax.random.key(0), _images(), train=False)
  assert set(variables) == {"params"}   # no BatchNorm
  out = net.apply(variables, _images(), train=True)
  assert sorted(out) == [0, 1, 2, 3]
  for s, disp in out.items():
    assert disp.shape == (2, SIZE >> s, SIZE >> s, 1) and disp.dtype == jnp.float32
    assert 0 < float(disp.min()) and float(disp.max()) < 1
  with pytest.raises(ValueError, match="multiples of 32"):
    net.apply(variables, jnp.zeros((1, 48, 64, 3)), train=False)


def test_adapters_start_at_zero_so_step_0_is_the_loaded_model():
  plain = models.build_networks(_model_cfg("all")).depth
  adapted = models.build_networks(_model_cfg("lora")).depth
  base = plain.init(jax.random.key(0), _images(), train=False)
  base = jax.tree_util.tree_map_with_path(   # layer scales of 1, not 1e-5: the blocks' branches then count
      lambda p, v: jnp.ones_like(v) if "'ls" in jax.tree_util.keystr(p) else v, base)
  with_adapters = adapted.init(jax.random.key(1), _images(), train=False)["params"]
  # the adapted net holds the plain net's params plus lora_a / lora_b on each block's fc1 and fc2
  extra = {jax.tree_util.keystr(p) for p, _ in jax.tree_util.tree_leaves_with_path(with_adapters)} - {
      jax.tree_util.keystr(p) for p, _ in jax.tree_util.tree_leaves_with_path(base["params"])}
  assert len(extra) == 2 * 2 * TINY_VIT.blocks and all("lora_" in k for k in extra), extra

  def load(tree, into):   # the plain params into the adapted tree, adapters kept
    return {k: load(tree[k], v) if isinstance(v, dict) else (v if k.startswith("lora_") else tree[k])
            for k, v in into.items()}
  params = load(base["params"], with_adapters)
  expected = plain.apply(base, _images(), train=False)
  got = adapted.apply({"params": params}, _images(), train=False)
  for s in expected:
    np.testing.assert_array_equal(got[s], expected[s])
  moved = jax.tree_util.tree_map_with_path(
      lambda p, v: v + 0.1 if "lora_b" in jax.tree_util.keystr(p) else v, params)
  assert np.abs(adapted.apply({"params": moved}, _images(), train=False)[0] - expected[0]).max() > 1e-3


@pytest.mark.parametrize("finetune, encoder_moves, adapters_move",
                         [("all", True, None), ("freeze_encoder", False, None), ("lora", False, True)])
def test_finetune_modes_update_only_what_they_train(finetune, encoder_moves, adapters_move):
  model_cfg = _model_cfg(finetune)
  net = models.build_networks(model_cfg).depth
  params = {"depth": net.init(jax.random.key(0), _images(), train=False)["params"]}
  params["depth"] = jax.tree_util.tree_map_with_path(   # non-zero adapters, so that their gradients are too
      lambda p, v: v + 0.05 if "lora_b" in jax.tree_util.keystr(p) else v, params["depth"])
  tx = make_optimizer(config.OptimConfig(learning_rate=1e-2), ("depth",), 100, fixed=fixed_leaves(model_cfg))

  def loss(p):
    return sum(jnp.mean(d) for d in net.apply({"params": p["depth"]}, _images(), train=True).values())
  updates, _ = tx.update(jax.grad(loss)(params), tx.init(params), params)
  # the updates, not the updated values: an adapter whose gradient is ~1e-16 gets an Adam step of ~1e-10, which a
  # float32 weight of ~0.1 cannot show
  changed = {jax.tree_util.keystr(p): bool(np.any(np.asarray(u) != 0))
             for p, u in jax.tree_util.tree_leaves_with_path(updates["depth"])}
  encoder = {k: v for k, v in changed.items() if k.startswith("['encoder']") and "lora_" not in k}
  assert any(encoder.values()) if encoder_moves else not any(encoder.values())
  adapters = [v for k, v in changed.items() if "lora_" in k]
  assert (all(adapters) and adapters) if adapters_move else not adapters
  assert all(v for k, v in changed.items() if k.startswith(("['neck']['refinenet1']", "['conv_depth_1']")))


def test_a_resnet_config_keeps_its_fingerprint_and_vit_settings_change_a_vit_one():
  resnet = config.Config()
  changed_vit = dataclasses.replace(resnet, model=dataclasses.replace(resnet.model, vit=TINY_VIT))
  assert config.model_fingerprint(changed_vit) == config.model_fingerprint(resnet)
  vit = dataclasses.replace(resnet, model=_model_cfg("lora"))
  other_rank = dataclasses.replace(resnet, model=dataclasses.replace(
      vit.model, vit=dataclasses.replace(vit.model.vit, lora_rank=3)))
  assert len({config.model_fingerprint(c) for c in (resnet, vit, other_rank)}) == 3
  with pytest.raises(ValueError, match="heads=5 must divide dim=32"):
    config.validate(dataclasses.replace(vit, model=dataclasses.replace(
        vit.model, vit=dataclasses.replace(TINY_VIT, heads=5))))
  with pytest.raises(ValueError, match="model.vit.finetune='half'"):
    config.load_config("delightmono_vitb", ["model.vit.finetune=half"])


# ------------------------------------------------------------------------------------ import and training

def _tiny_vit_cfg(workdir_name, max_steps, init_weights="", base="delightmono_vitb"):
  """The shipped ViT-B config ``base`` at the tiny ViT's sizes, 64x64, batch 2."""
  cfg = config.from_file(base)
  cfg = dataclasses.replace(cfg, name=workdir_name, model=dataclasses.replace(cfg.model, vit=dataclasses.replace(
      TINY_VIT, finetune=cfg.model.vit.finetune)))
  return dataclasses.replace(
      cfg, data=dataclasses.replace(cfg.data, height=SIZE, width=SIZE, augment=True),
      train=dataclasses.replace(cfg.train, batch_size=2, max_steps=max_steps, log_every=1, image_every=0,
                                checkpoint_every=2, val_max_batches=1, init_weights=init_weights))


def _networks(cfg):
  """The real ViT depth net of the config; tiny stand-ins for the three others (their own tests cover them)."""
  return tiny_networks(cfg.model.scales)._replace(depth=models.build_networks(cfg.model).depth)


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
  return str(data_trees.make_synthetic(str(tmp_path_factory.mktemp("synthetic")), sequences=2, frames=8, height=SIZE,
                                       width=SIZE))


@pytest.fixture(scope="module")
def imported(tmp_path_factory):
  """A Depth Anything file (the original release's naming) of the tiny sizes, imported with import-weights."""
  net = models.DepthAnything(TINY_VIT)
  params = jax.tree.map(np.asarray, net.init(jax.random.key(5), jnp.zeros((1, 56, 56, 3)))["params"])
  folder = tmp_path_factory.mktemp("weights")
  np.savez(folder / "depth_anything.npz", **da.to_depth_anything(params, "original"))
  overrides = ["model.depth_backbone='vit'", "model.vit.finetune='lora'"] + [
      f"model.vit.{f.name}={getattr(TINY_VIT, f.name)!r}" for f in dataclasses.fields(TINY_VIT)
      if f.name != "finetune"]
  code = cli.main(["import-weights", "--depth-anything", str(folder / "depth_anything.npz"), "--config",
                   "delightmono_r18", "--out", str(folder / "ckpt"), *overrides])
  assert code == 0
  return params, str(folder / "ckpt")


def test_import_weights_fills_the_vit_depth_net_from_a_depth_anything_file(imported):
  params, checkpoint = imported
  depth = load_variables(checkpoint)["depth"]["params"]
  np.testing.assert_array_equal(depth["encoder"]["blocks_1"]["fc1"]["dense"]["kernel"],
                                params["encoder"]["blocks_1"]["fc1"]["dense"]["kernel"])
  np.testing.assert_array_equal(depth["neck"]["refinenet2"]["out_conv"]["kernel"],
                                params["neck"]["refinenet2"]["out_conv"]["kernel"])
  assert not depth["encoder"]["blocks_0"]["fc2"]["lora_b"].any() and "conv_depth_1" in depth


def test_import_weights_names_a_config_that_has_no_vit_depth_net(tmp_path, capsys):
  np.savez(tmp_path / "da.npz", x=np.zeros(1))
  assert cli.main(["import-weights", "--depth-anything", str(tmp_path / "da.npz"), "--config", "delightmono_r18",
                   "--out", str(tmp_path / "out")]) == 2
  assert "model.depth_backbone='resnet'; it needs 'vit'" in capsys.readouterr().err


def test_weights_of_other_vit_settings_and_a_monodepth2_export_are_refused(dataset, imported, tmp_path):
  _, checkpoint = imported
  cfg = _tiny_vit_cfg("vit_other", 2, checkpoint)
  other = dataclasses.replace(cfg, model=dataclasses.replace(cfg.model, vit=dataclasses.replace(TINY_VIT, lora_rank=3)))
  with pytest.raises(ValueError, match="group 'depth' does not match the model .*model.depth_backbone and model.vit"):
    loop.train(other, tmp_path / "w", dataset, networks=_networks(other))
  from delightmono_jax.eval.export_cli import export_monodepth2
  with pytest.raises(ValueError, match="model.depth_backbone='vit'; Monodepth2's files hold a ResNet one"):
    export_monodepth2(cfg, {}, tmp_path / "export")


@pytest.mark.slow
def test_tiny_vit_config_trains_from_imported_weights_and_resumes_exactly(dataset, imported, tmp_path):
  _, checkpoint = imported
  whole = loop.train(_tiny_vit_cfg("vit_whole", 4, checkpoint), tmp_path / "whole", dataset,
                     networks=_networks(_tiny_vit_cfg("x", 4)))
  loop.train(_tiny_vit_cfg("vit_split", 2, checkpoint), tmp_path / "split", dataset,
             networks=_networks(_tiny_vit_cfg("x", 2)))
  resumed = loop.train(_tiny_vit_cfg("vit_split", 4, checkpoint), tmp_path / "split", dataset, resume=True,
                       networks=_networks(_tiny_vit_cfg("x", 4)))
  assert int(resumed.state.step) == 4
  for a, b in zip(jax.tree.leaves(whole.state.params), jax.tree.leaves(resumed.state.params), strict=True):
    np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
  start = load_variables(checkpoint)["depth"]["params"]["encoder"]
  trained = jax.tree.map(np.asarray, jax.device_get(whole.state.params["depth"]["encoder"]))
  # lora: the encoder's weights are the imported ones after training; its adapters have moved
  np.testing.assert_array_equal(trained["blocks_2"]["query"]["dense"]["kernel"],
                                start["blocks_2"]["query"]["dense"]["kernel"])
  assert not np.array_equal(trained["blocks_2"]["fc1"]["lora_b"], start["blocks_2"]["fc1"]["lora_b"])


@pytest.mark.slow
def test_the_tiny_variant_of_monodepth2_vitb_trains_from_imported_weights(dataset, imported, tmp_path):
  """The Monodepth2 ViT config trains the imported net (its resume is the loop's, tested with the ViT above)."""
  _, checkpoint = imported
  cfg = _tiny_vit_cfg("md2_vit", 2, checkpoint, base="monodepth2_vitb")
  assert not cfg.loss.use_degradation and cfg.model.vit.finetune == "lora"
  whole = loop.train(cfg, tmp_path / "whole", dataset, networks=_networks(cfg))
  assert int(whole.state.step) == 2 and all(np.isfinite(h["loss"]) for h in whole.history)
  start = load_variables(checkpoint)["depth"]["params"]
  trained = jax.tree.map(np.asarray, jax.device_get(whole.state.params["depth"]))
  np.testing.assert_array_equal(trained["encoder"]["blocks_0"]["fc1"]["dense"]["kernel"],
                                start["encoder"]["blocks_0"]["fc1"]["dense"]["kernel"])
  assert not np.array_equal(trained["neck"]["refinenet1"]["out_conv"]["kernel"],
                            start["neck"]["refinenet1"]["out_conv"]["kernel"])
