"""Depth Anything in Flax against ``transformers``' ``DepthAnythingForDepthEstimation`` (random weights, two input
sizes, one of which interpolates the position embeddings), the three checkpoint namings, and torch's resizes."""
import dataclasses
import re

import delightmono_jax  # noqa: F401
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.test_util import check_grads

from delightmono_jax import config, models
from delightmono_jax.ops import resize
from delightmono_jax.weights import depth_anything as da

torch = pytest.importorskip("torch", reason="torch is not installed (optional)")
transformers = pytest.importorskip("transformers", reason="transformers is not installed (optional)")

TINY = config.ViTConfig(dim=32, blocks=4, heads=2, patch_size=14, pretrain_grid=4, feature_blocks=(0, 1, 2, 3),
                        interpolate_offset=0.0, dpt_features=16, dpt_channels=(8, 16, 24, 32))
HEAD_HIDDEN = 8


def _hf_config(vit: config.ViTConfig, head_hidden: int):
  backbone = transformers.Dinov2Config(
      hidden_size=vit.dim, num_hidden_layers=vit.blocks, num_attention_heads=vit.heads, mlp_ratio=4,
      patch_size=vit.patch_size, image_size=vit.patch_size * vit.pretrain_grid,
      out_indices=[b + 1 for b in vit.feature_blocks], apply_layernorm=True, reshape_hidden_states=False)
  return transformers.DepthAnythingConfig(backbone_config=backbone, fusion_hidden_size=vit.dpt_features,
                                          neck_hidden_sizes=list(vit.dpt_channels), head_hidden_size=head_hidden,
                                          reassemble_hidden_size=vit.dim)


@pytest.fixture(scope="module")
def hf_model():
  """The tiny transformers model, every weight moved off its initial value (layer norms and layer scales around 1),
  so that no part can be skipped or confused without changing the output."""
  torch.manual_seed(0)
  model = transformers.DepthAnythingForDepthEstimation(_hf_config(TINY, HEAD_HIDDEN)).eval()
  with torch.no_grad():
    for name, p in model.named_parameters():
      p.copy_(torch.randn_like(p) * 0.2 + (1.0 if name.endswith(("norm1.weight", "norm2.weight", "layernorm.weight",
                                                                   "lambda1")) else 0.0))
  return model


def _state_dict(model):
  return {k: v.detach().numpy().copy() for k, v in model.state_dict().items()}


def _flax_params(state_dict, net=None, ignore_head=False):
  net = net or models.DepthAnything(TINY, HEAD_HIDDEN)
  x = jnp.zeros((1, 14 * TINY.pretrain_grid, 14 * TINY.pretrain_grid, 3))
  initial = jax.tree.map(np.asarray, net.init(jax.random.key(0), x)["params"])
  return da.from_depth_anything(state_dict, initial, ignore_head=ignore_head)


# ------------------------------------------------------------------------------------------------- resizes

@pytest.mark.parametrize("n_in, n_out, scale", [(4, 3, None), (4, 7, None), (37, 16, None), (4, 5, 5.1 / 4),
                                                (37, 20, 20.1 / 37), (5, 5, None)])
def test_bicubic_matrix_is_torch_interpolate(n_in, n_out, scale):
  x = np.random.default_rng(0).normal(size=(1, 2, n_in, n_in)).astype(np.float32)
  kwargs = {"size": (n_out, n_out)} if scale is None else {"scale_factor": (scale, scale)}
  expected = torch.nn.functional.interpolate(torch.from_numpy(x), mode="bicubic", align_corners=False, **kwargs)
  got = resize.resize_bicubic(jnp.asarray(x.transpose(0, 2, 3, 1)), n_out, n_out,
                              None if scale is None else (scale, scale))
  np.testing.assert_allclose(np.asarray(got).transpose(0, 3, 1, 2), expected.numpy(), rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("size_in, size_out", [((3, 5), (6, 10)), ((8, 10), (14, 17)), ((16, 20), (7, 3)),
                                               ((4, 4), (1, 1))])
def test_bilinear_align_corners_is_torch_interpolate(size_in, size_out):
  x = np.random.default_rng(1).normal(size=(2, 3) + size_in).astype(np.float32)
  expected = torch.nn.functional.interpolate(torch.from_numpy(x), size=size_out, mode="bilinear", align_corners=True)
  got = resize.resize_bilinear_align_corners(jnp.asarray(x.transpose(0, 2, 3, 1)), *size_out)
  np.testing.assert_allclose(np.asarray(got).transpose(0, 3, 1, 2), expected.numpy(), rtol=1e-5, atol=1e-6)


def test_resizes_are_differentiable_linear_maps():
  x = jax.random.normal(jax.random.key(0), (1, 4, 5, 2))
  check_grads(lambda v: resize.resize_bicubic(v, 7, 3), (x,), order=1, modes=["rev"])
  ones = resize.resize_bilinear_align_corners(jnp.ones((1, 3, 4, 1)), 9, 2)
  np.testing.assert_allclose(ones, 1.0, rtol=1e-6)   # the weights of every output sum to 1


# ------------------------------------------------------------------------------------------------- network

@pytest.mark.parametrize("height, width", [(56, 56), (42, 70)])   # the pretraining grid; 3x5, interpolated
def test_outputs_equal_transformers_depth_anything(hf_model, height, width):
  x = np.random.default_rng(2).normal(size=(2, 3, height, width)).astype(np.float32)
  with torch.no_grad():
    expected = hf_model(pixel_values=torch.from_numpy(x)).predicted_depth.numpy()
  params = _flax_params(_state_dict(hf_model))
  got = np.asarray(models.DepthAnything(TINY, HEAD_HIDDEN).apply({"params": params}, x.transpose(0, 2, 3, 1)))
  assert got.shape == expected.shape == (2, height, width)
  assert np.abs(expected).max() > 0.1   # the output is not a dead ReLU
  assert np.abs(got - expected).max() <= 1e-4 * np.abs(expected).max()


def test_original_dinov2_interpolation_uses_the_scale_factor_with_its_offset():
  vit = models.VisionTransformer(patch_size=14, dim=8, depth=1, heads=2, pretrain_grid=4, feature_blocks=(0,),
                                 interpolate_offset=0.1)
  pos_embed = np.random.default_rng(3).normal(size=(1, 17, 8)).astype(np.float32)
  got = np.asarray(vit.position_embedding(jnp.asarray(pos_embed), 3, 5))
  grid = torch.from_numpy(pos_embed[:, 1:].reshape(1, 4, 4, 8)).permute(0, 3, 1, 2)
  expected = torch.nn.functional.interpolate(grid, scale_factor=(3.1 / 4, 5.1 / 4), mode="bicubic")
  np.testing.assert_allclose(got[0, 1:], expected.permute(0, 2, 3, 1).reshape(15, 8).numpy(), rtol=1e-5, atol=1e-6)
  np.testing.assert_array_equal(got[0, 0], pos_embed[0, 0])
  size_based = np.asarray(dataclasses.replace(vit, interpolate_offset=0.0).position_embedding(jnp.asarray(pos_embed),
                                                                                                3, 5))
  assert np.abs(size_based - got).max() > 1e-3   # the two conventions differ


# ------------------------------------------------------------------------------------------------- namings

@pytest.mark.parametrize("dialect", da.DIALECTS)
def test_every_naming_round_trips_through_the_flax_params(hf_model, dialect):
  params = _flax_params(_state_dict(hf_model))
  state_dict = da.to_depth_anything(params, dialect)
  assert da.detect_dialect(state_dict) == dialect
  again = da.from_depth_anything(state_dict, jax.tree.map(np.zeros_like, params))
  for a, b in zip(jax.tree.leaves(again), jax.tree.leaves(params), strict=True):
    np.testing.assert_array_equal(a, b)
  reference = _state_dict(hf_model)
  if dialect == da.detect_dialect(reference):   # transformers 5 names hf, earlier releases hf_hub
    assert set(state_dict) == set(reference)
    residual = "neck.fusion_stage.layers.0.residual_layer1.convolution"
    never_used = {"backbone.embeddings.mask_token"}
    never_used |= {f"{residual}{c}.{leaf}" for c in "12" for leaf in ("weight", "bias")}
    for key, value in state_dict.items():
      if key in never_used:
        assert not value.any()
      else:
        np.testing.assert_array_equal(value, reference[key], err_msg=key)


def test_vit_b_names_and_shapes_are_transformers_and_the_original_release():
  vit_b = config.ViTConfig(interpolate_offset=0.0, feature_blocks=(2, 5, 8, 11))
  with torch.device("meta"):
    reference = transformers.DepthAnythingForDepthEstimation(_hf_config(vit_b, 32)).state_dict()
  shapes = jax.eval_shape(models.DepthAnything(vit_b).init, jax.random.key(0), jnp.zeros((1, 518, 518, 3)))
  params = jax.tree.map(lambda s: np.broadcast_to(np.zeros((), np.float32), s.shape), shapes["params"])
  hf = da.to_depth_anything(params, da.detect_dialect(reference))
  assert {k: tuple(v.shape) for k, v in hf.items()} == {k: tuple(v.shape) for k, v in reference.items()}
  original = {k: v.shape for k, v in da.to_depth_anything(params, "original").items()}
  assert len(original) == len(hf) - 2 * 2 * 12   # query, key, value fused into one qkv (weight and bias) per block
  assert original["pretrained.blocks.11.attn.qkv.weight"] == (2304, 768)
  assert original["pretrained.pos_embed"] == (1, 1370, 768)
  assert original["depth_head.resize_layers.0.weight"] == (96, 96, 4, 4)
  assert original["depth_head.resize_layers.3.weight"] == (768, 768, 3, 3)
  assert original["depth_head.scratch.refinenet4.resConfUnit1.conv1.weight"] == (128, 128, 3, 3)
  assert original["depth_head.scratch.output_conv2.2.weight"] == (1, 32, 1, 1)
  assert original["pretrained.mask_token"] == (1, 768)
  assert sum(int(np.prod(s)) for s in original.values()) == sum(v.numel() for v in reference.values())


def test_a_file_that_does_not_fit_names_what_is_wrong(hf_model):
  state_dict = _state_dict(hf_model)
  params = _flax_params(state_dict)
  broken = dict(da.to_depth_anything(params, "hf"))
  del broken["neck.convs.2.weight"]
  broken["backbone.encoder.layer.0.mlp.fc1.weight"] = np.zeros((7, 32), np.float32)
  broken["extra.weight"] = np.zeros(1, np.float32)
  with pytest.raises(ValueError) as error:
    da.from_depth_anything(broken, params, what="model.pth")
  message = str(error.value)
  assert "model.pth (hf naming" in message and "missing keys: neck.convs.2.weight" in message
  assert "unexpected keys: extra.weight" in message
  assert "backbone.encoder.layer.0.mlp.fc1.weight got (7, 32) expected (128, 32)" in message
  with pytest.raises(ValueError, match="not a Depth Anything state dict"):
    da.detect_dialect({"encoder.conv1.weight": np.zeros(1)})
  original = dict(da.to_depth_anything(params, "original"))
  qkv = "pretrained.blocks.0.attn.qkv.weight"
  for bad in (np.zeros((), np.float32), np.zeros((original[qkv].shape[0] + 1, original[qkv].shape[1]), np.float32)):
    with pytest.raises(ValueError, match=rf"shape mismatch: {re.escape(qkv)} got {re.escape(str(bad.shape))} "
                                         r"expected \(\d+, \d+\) \(a third of it\)"):
      da.from_depth_anything({**original, qkv: bad}, params)
