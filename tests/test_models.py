"""The four networks: shapes, dtypes, BatchNorm behaviour, padding, variable groups."""
import functools

import delightmono_jax  # noqa: F401
import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from delightmono_jax import config, models
from delightmono_jax.xla_cpu import max_pool_3x3_stride2


def _shapes(module, x, train=False):
  variables = jax.eval_shape(functools.partial(module.init, train=train), jax.random.key(0), x)
  return variables, jax.eval_shape(functools.partial(module.apply, train=train), variables, x)


def _ceil_halvings(n, k):
  for _ in range(k):
    n = -(-n // 2)
  return n


def _images(shape, seed=0):
  return jnp.asarray(np.random.default_rng(seed).uniform(size=shape), jnp.float32)


@pytest.mark.parametrize("num_layers, channels", [
    (18, (64, 64, 128, 256, 512)), (34, (64, 64, 128, 256, 512)), (50, (64, 256, 512, 1024, 2048))])
@pytest.mark.parametrize("height, width", [(256, 320), (50, 70)])
def test_encoder_feature_shapes_follow_torch(num_layers, channels, height, width):
  # torch: each stride-2 conv/pool with its padding maps n to ceil(n / 2); level i is at 2^(i+1) reduction.
  _, features = _shapes(models.ResNetEncoder(num_layers), jax.ShapeDtypeStruct((2, height, width, 3), jnp.float32))
  assert models.encoder_channels(num_layers) == channels
  assert [f.shape for f in features] == [
      (2, _ceil_halvings(height, i + 1), _ceil_halvings(width, i + 1), c) for i, c in enumerate(channels)]


def test_encoder_rejects_wrong_channels_and_depth():
  with pytest.raises(ValueError, match=r"expected \[B,H,W,6\]"):
    _shapes(models.ResNetEncoder(18, num_input_images=2), jax.ShapeDtypeStruct((1, 64, 64, 3), jnp.float32))
  with pytest.raises(ValueError, match="num_layers: got 101"):
    _shapes(models.ResNetEncoder(101), jax.ShapeDtypeStruct((1, 64, 64, 3), jnp.float32))


@pytest.mark.parametrize("height, width", [(50, 64), (64, 70)])
def test_depth_net_rejects_sizes_not_multiple_of_32(height, width):
  with pytest.raises(ValueError, match=f"{height}x{width}.*multiples of 32"):
    _shapes(models.DepthNet(), jax.ShapeDtypeStruct((1, height, width, 3), jnp.float32))


def test_depth_and_pose_output_shapes_and_parameter_counts():
  variables, disps = _shapes(models.DepthNet(scales=(0, 1, 2, 3)), jax.ShapeDtypeStruct((2, 96, 128, 3), jnp.float32))
  assert {s: (d.shape, d.dtype) for s, d in disps.items()} == {
      s: ((2, 96 // 2 ** s, 128 // 2 ** s, 1), jnp.float32) for s in range(4)}
  count = lambda v: sum(int(np.prod(x.shape)) for x in jax.tree.leaves(v["params"]))
  # torchvision ResNet-18 without fc: 11,176,512; Monodepth2's decoder: 3,152,724.
  assert count({"params": variables["params"]["encoder"]}) == 11_176_512
  assert count({"params": variables["params"]["decoder"]}) == 3_152_724
  pose_vars, (axisangle, translation) = _shapes(models.PoseNet(), jax.ShapeDtypeStruct((2, 64, 96, 6), jnp.float32))
  assert axisangle.shape == translation.shape == (2, 3)
  assert pose_vars["params"]["encoder"]["conv1"]["kernel"].shape == (7, 7, 6, 64)
  assert pose_vars["params"]["decoder"]["pose_2"]["kernel"].shape == (1, 1, 256, 12)   # 2 frames x 6


def test_reflectance_net_layout():
  variables, reflectance = _shapes(models.ReflectanceNet(), jax.ShapeDtypeStruct((2, 40, 32, 3), jnp.float32))
  assert reflectance.shape == (2, 40, 32, 3) and reflectance.dtype == jnp.float32
  params = variables["params"]
  assert params["conv0"]["conv"]["kernel"].shape == (9, 9, 4, 64)      # concat(max_c(I), I) -> 64
  assert [params[f"convs_{i}"]["conv"]["kernel"].shape for i in range(5)] == [(3, 3, 64, 64)] * 5
  assert params["recon"]["conv"]["kernel"].shape == (3, 3, 64, 3)
  assert "batch_stats" not in variables


def test_reflectance_replicate_padding_keeps_constant_images_constant():
  # With replicate padding every conv sees the same neighbourhood everywhere on a constant image; zero padding
  # would make the border differ.
  # 64 channels: with 8, some draws leave every ReLU dead and the net a constant 0.5, which passes vacuously
  net = models.ReflectanceNet(channels=64, num_layers=2)
  x = jnp.full((1, 16, 16, 3), 0.3)
  variables = net.init(jax.random.key(1), x)
  out = net.apply(variables, x)
  np.testing.assert_allclose(out, jnp.broadcast_to(out[:, :1, :1], out.shape), rtol=1e-6, atol=1e-6)
  assert float(out.min()) > 0 and float(out.max()) < 1 and float(jnp.abs(out - 0.5).max()) > 1e-4
  # the max over channels is an input: two images with equal means but different maxima differ
  y = jnp.concatenate([jnp.full((1, 16, 16, 1), 0.9), jnp.full((1, 16, 16, 2), 0.0)], -1)
  z = jnp.full((1, 16, 16, 3), 0.3)
  assert not np.allclose(net.apply(variables, y), net.apply(variables, z))


def test_illumination_net_regresses_three_raw_values():
  variables, raw = _shapes(models.IlluminationNet(), jax.ShapeDtypeStruct((2, 64, 64, 3), jnp.float32))
  assert raw.shape == (2, 3) and raw.dtype == jnp.float32
  assert variables["params"]["head"]["kernel"].shape == (512, 3)


@pytest.fixture(scope="module")
def encoder_and_variables():
  encoder = models.ResNetEncoder(18)
  x = _images((2, 32, 32, 3))
  return encoder, encoder.init(jax.random.key(0), x, train=False), x


def test_batch_norm_eval_uses_running_statistics(encoder_and_variables):
  encoder, variables, x = encoder_and_variables
  apply = jax.jit(encoder.apply, static_argnames=("train", "mutable"))
  perturbed = dict(variables, batch_stats=jax.tree.map(lambda s: s + 0.5, variables["batch_stats"]))
  eval_out = apply(variables, x, train=False)[-1]
  eval_moved = apply(perturbed, x, train=False)[-1]
  assert float(jnp.max(jnp.abs(eval_out - eval_moved))) > 1e-2
  # train mode normalises with the batch statistics: the stored ones do not change the output ...
  train_out, updates = apply(variables, x, train=True, mutable=("batch_stats",))
  train_moved, _ = apply(perturbed, x, train=True, mutable=("batch_stats",))
  np.testing.assert_allclose(train_out[-1], train_moved[-1], rtol=1e-5, atol=1e-5)
  # ... and are updated with torch's momentum 0.1: new = 0.9 old + 0.1 batch mean (old mean = 0 at init).
  old = variables["batch_stats"]["bn1"]["mean"]
  new = updates["batch_stats"]["bn1"]["mean"]
  assert float(jnp.max(jnp.abs(new - old))) > 0
  conv1 = jax.lax.conv_general_dilated(
      (x - 0.45) / 0.225, variables["params"]["conv1"]["kernel"], (2, 2), ((3, 3), (3, 3)),
      dimension_numbers=("NHWC", "HWIO", "NHWC"))
  np.testing.assert_allclose(new, 0.1 * conv1.mean(axis=(0, 1, 2)), rtol=1e-4, atol=1e-6)
  # The running variance moves towards the unbiased batch variance, as torch's does (old var = 1 at init).
  count = conv1.shape[0] * conv1.shape[1] * conv1.shape[2]
  unbiased = np.asarray(conv1).reshape(-1, conv1.shape[-1]).var(axis=0) * count / (count - 1)
  np.testing.assert_allclose(updates["batch_stats"]["bn1"]["var"], 0.9 + 0.1 * unbiased, rtol=1e-4)


@pytest.mark.parametrize("shape", [(2, 9, 12, 3), (1, 8, 7, 2)])
def test_max_pool_equals_reduce_window_max_pool_and_its_gradient(shape):
  x = _images(shape)
  reference = lambda v: nn.max_pool(v, (3, 3), strides=(2, 2), padding=((1, 1), (1, 1)))  # noqa: E731
  np.testing.assert_array_equal(max_pool_3x3_stride2(x), reference(x))
  cotangent = jnp.asarray(np.random.default_rng(4).normal(size=reference(x).shape), jnp.float32)
  np.testing.assert_allclose(jax.vjp(max_pool_3x3_stride2, x)[1](cotangent)[0],
                             jax.vjp(reference, x)[1](cotangent)[0], rtol=1e-6, atol=1e-6)


@pytest.mark.slow
@pytest.mark.parametrize("group, inputs", [("depth", 3), ("pose", 6), ("reflectance", 3), ("illumination", 3)])
def test_mixed_precision_keeps_float32_parameters_and_outputs(group, inputs):
  low_net = getattr(models.build_networks(config.ModelConfig(dtype="bfloat16")), group)
  full_net = getattr(models.build_networks(config.ModelConfig()), group)
  x = _images((1, 32, 32, inputs))
  variables = low_net.init(jax.random.key(0), x, train=False)
  assert {leaf.dtype for leaf in jax.tree.leaves(variables)} == {jnp.dtype(jnp.float32)}
  apply = jax.jit(lambda net, v: net.apply(v, x, train=False), static_argnums=0)
  low, full = jax.tree.leaves(apply(low_net, variables)), jax.tree.leaves(apply(full_net, variables))
  assert all(out.dtype == jnp.float32 for out in low)
  for a, b in zip(low, full, strict=True):
    # computed in bfloat16 (8 significant bits), to within a few of its roundings (measured: at most 7e-3)
    assert 0 < np.max(np.abs(a - b)) <= 2e-2 * np.max(np.abs(b))


def test_an_unknown_compute_dtype_is_refused():
  with pytest.raises(ValueError, match="model.dtype: got 'float16'"):
    models.build_networks(config.ModelConfig(dtype="float16"))


@pytest.mark.slow
def test_init_variables_gives_four_groups():
  nets = models.build_networks(config.ModelConfig())
  variables = models.init_variables(nets, jax.random.key(0), 64, 64)
  assert set(variables) == set(models.GROUPS) == {"depth", "pose", "reflectance", "illumination"}
  for group in ("depth", "pose", "illumination"):
    assert set(variables[group]) == {"params", "batch_stats"}
    assert set(variables[group]["params"]) >= {"encoder"}
  assert set(variables["reflectance"]) == {"params"}
  assert isinstance(variables["depth"]["params"], dict)
  pair = _images((2, 64, 64, 6))
  (axisangle, translation), _ = nets.pose.apply(variables["pose"], pair, train=True, mutable=["batch_stats"])
  assert axisangle.shape == translation.shape == (2, 3)
  assert float(jnp.max(jnp.abs(translation))) < 0.1   # scaled by pose_scale = 0.01
