"""Weight conversion: layouts, round trips, errors, files, checkpoints, the CLI, and torch references."""
import collections

import delightmono_jax  # noqa: F401
import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from delightmono_jax import cli, config, models, weights
from delightmono_jax.weights import templates

try:
  import torch
except ImportError:
  torch = None
needs_torch = pytest.mark.skipif(torch is None, reason="torch is not installed (optional)")


def _random_like(template, seed=0):
  rng = np.random.default_rng(seed)
  return jax.tree.map(lambda s: rng.uniform(0.5, 1.5, s.shape).astype(np.float32), template)


def _equal(a, b):
  return jax.tree.structure(a) == jax.tree.structure(b) and all(
      np.array_equal(x, y) for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)))


# ---------------------------------------------------------------------------------------------- layouts

def test_conv_filter_layout_against_numpy_correlation():
  # torch OIHW filter with distinct entries; torch's conv2d is a cross-correlation.
  weight = np.arange(2 * 3 * 3 * 2, dtype=np.float32).reshape(2, 3, 3, 2) / 10 - 1   # O=2, I=3, kh=3, kw=2
  bias = np.array([0.5, -0.25], np.float32)
  conv = nn.Conv(2, (3, 2), padding="VALID")
  x = np.random.default_rng(0).normal(size=(1, 6, 5, 3)).astype(np.float32)
  template = jax.eval_shape(conv.init, jax.random.key(0), x)
  variables = weights.from_torch({"c.weight": weight, "c.bias": bias}, template, lambda path: "c", "conv")
  expected = np.zeros((1, 4, 4, 2), np.float32)
  for y in range(4):
    for u in range(4):
      expected[0, y, u] = np.einsum("hwi,oihw->o", x[0, y:y + 3, u:u + 2], weight) + bias
  np.testing.assert_allclose(conv.apply(variables, x), expected, rtol=1e-5, atol=1e-5)
  back = weights.to_torch(variables, lambda path: "c")
  np.testing.assert_array_equal(back["c.weight"], weight)


def test_dense_layout_matches_torch_linear():
  weight = np.arange(6, dtype=np.float32).reshape(3, 2)   # torch Linear [out=3, in=2]
  dense = nn.Dense(3)
  template = jax.eval_shape(dense.init, jax.random.key(0), np.zeros((1, 2), np.float32))
  variables = weights.from_torch({"fc.weight": weight, "fc.bias": np.ones(3, np.float32)}, template,
                                 lambda path: "fc", "dense")
  x = np.array([[1.0, -2.0]], np.float32)
  np.testing.assert_allclose(dense.apply(variables, x), x @ weight.T + 1, rtol=1e-6)


# ------------------------------------------------------------------------------------------- round trips

@pytest.mark.parametrize("num_layers", [18, 34, 50])
def test_resnet_round_trip_is_identity(num_layers):
  variables = _random_like(templates.resnet_template(num_layers))
  state_dict = weights.resnet_to_torchvision(variables)
  assert "layer1.0.bn1.running_mean" in state_dict and "layer2.0.downsample.0.weight" in state_dict
  assert weights.infer_num_layers(state_dict) == num_layers
  assert _equal(weights.resnet_from_torchvision(state_dict, num_layers), variables)


def test_decoder_round_trips_are_identity_and_use_monodepth2_names():
  depth = _random_like(templates.depth_decoder_template(18, (0, 1, 2, 3)))
  state_dict = weights.depth_decoder_to_monodepth2(depth)
  assert sorted(state_dict) == sorted(
      [f"decoder.{k}.conv.conv.{p}" for k in range(10) for p in ("weight", "bias")]
      + [f"decoder.{k}.conv.{p}" for k in range(10, 14) for p in ("weight", "bias")])
  assert state_dict["decoder.0.conv.conv.weight"].shape == (256, 512, 3, 3)     # (upconv, 4, 0)
  assert state_dict["decoder.9.conv.conv.weight"].shape == (16, 16, 3, 3)       # (upconv, 0, 1)
  assert state_dict["decoder.10.conv.weight"].shape == (1, 16, 3, 3)            # (dispconv, 0)
  assert state_dict["decoder.13.conv.weight"].shape == (1, 128, 3, 3)           # (dispconv, 3)
  assert _equal(weights.depth_decoder_from_monodepth2(state_dict), depth)
  pose = _random_like(templates.pose_decoder_template(18))
  state_dict = weights.pose_decoder_to_monodepth2(pose)
  assert {k: v.shape for k, v in state_dict.items() if k.endswith("weight")} == {
      "net.0.weight": (256, 512, 1, 1), "net.1.weight": (256, 256, 3, 3), "net.2.weight": (256, 256, 3, 3),
      "net.3.weight": (12, 256, 1, 1)}
  assert _equal(weights.pose_decoder_from_monodepth2(state_dict), pose)


def test_six_channel_import_repeats_and_halves_conv1():
  state_dict = weights.resnet_to_torchvision(_random_like(templates.resnet_template(18)))
  pose = weights.resnet_from_torchvision(state_dict, 18, num_input_images=2)
  w = state_dict["conv1.weight"]
  expected = np.concatenate([w, w], axis=1) / 2
  np.testing.assert_array_equal(pose["params"]["conv1"]["kernel"], expected.transpose(2, 3, 1, 0))
  # a conv1 that already has 6 channels (Monodepth2's pose_encoder.pth) is kept as it is
  six = dict(state_dict, **{"conv1.weight": expected * 3})
  np.testing.assert_array_equal(weights.resnet_from_torchvision(six, 18, 2)["params"]["conv1"]["kernel"],
                                (expected * 3).transpose(2, 3, 1, 0))


def test_six_channel_encoder_on_a_repeated_image_equals_the_single_image_encoder():
  state_dict = weights.resnet_to_torchvision(_random_like(templates.resnet_template(18)))
  single = weights.resnet_from_torchvision(state_dict, 18)
  pair = weights.resnet_from_torchvision(state_dict, 18, num_input_images=2)
  x = np.random.default_rng(1).uniform(size=(1, 32, 32, 3)).astype(np.float32)
  a = models.ResNetEncoder(18).apply(single, x, train=False)
  b = models.ResNetEncoder(18, 2).apply(pair, np.concatenate([x, x], -1), train=False)
  for fa, fb in zip(a, b):
    np.testing.assert_allclose(fa, fb, rtol=1e-4, atol=1e-4 * float(jnp.abs(fa).max()))


# ------------------------------------------------------------------------------------------------ errors

def test_errors_name_missing_unexpected_and_mismatched_keys():
  state_dict = weights.resnet_to_torchvision(_random_like(templates.resnet_template(18)))
  state_dict["fc.weight"] = np.zeros((1000, 512), np.float32)    # torchvision's classifier: ignored
  del state_dict["layer3.1.bn2.running_var"]
  state_dict["layer5.0.conv1.weight"] = np.zeros((1, 1, 1, 1), np.float32)
  state_dict["layer1.0.conv2.weight"] = np.zeros((64, 64, 5, 5), np.float32)
  with pytest.raises(ValueError) as error:
    weights.resnet_from_torchvision(state_dict, 18)
  message = str(error.value)
  assert "ResNet-18" in message
  assert "missing keys: layer3.1.bn2.running_var" in message
  assert "unexpected keys: layer5.0.conv1.weight" in message
  assert "layer1.0.conv2.weight got (64, 64, 5, 5) expected (64, 64, 3, 3)" in message
  assert "fc.weight" not in message
  pose = weights.pose_decoder_to_monodepth2(_random_like(templates.pose_decoder_template(18)))
  with pytest.raises(ValueError, match=r"net.0.weight got \(256, 512, 1, 1\) expected \(256, 2048, 1, 1\)"):
    weights.pose_decoder_from_monodepth2(pose, num_layers=50)
  with pytest.raises(ValueError, match="layer3 has 0 blocks"):
    weights.infer_num_layers(pose)


# ------------------------------------------------------------------------------------------------- files

def test_state_dict_files_and_checkpoints(tmp_path):
  state_dict = {"a.weight": np.arange(6, dtype=np.float32).reshape(2, 3), "a.bias": np.ones(2, np.float32)}
  np.savez(tmp_path / "w.npz", **state_dict)
  from safetensors.numpy import save_file
  save_file(state_dict, str(tmp_path / "w.safetensors"))
  for name in ("w.npz", "w.safetensors"):
    loaded = weights.load_state_dict(tmp_path / name)
    assert loaded.keys() == state_dict.keys() and all(np.array_equal(loaded[k], state_dict[k]) for k in loaded)
  with pytest.raises(FileNotFoundError, match="nothing.npz"):
    weights.load_state_dict(tmp_path / "nothing.npz")
  (tmp_path / "w.bin").write_bytes(b"")
  with pytest.raises(ValueError, match="got suffix '.bin'"):
    weights.load_state_dict(tmp_path / "w.bin")
  groups = {"depth": {"params": {"x": {"kernel": state_dict["a.weight"]}},
                      "batch_stats": {"x": {"mean": state_dict["a.bias"]}}}}
  weights.save_variables(tmp_path / "ckpt", groups)
  assert _equal(weights.load_variables(tmp_path / "ckpt"), groups)
  with pytest.raises(ValueError, match="already exists"):
    weights.save_variables(tmp_path / "ckpt", groups)
  with pytest.raises(FileNotFoundError, match="does not exist"):
    weights.load_variables(tmp_path / "missing")


def test_torch_file_without_torch_says_so(tmp_path, monkeypatch):
  import sys
  monkeypatch.setitem(sys.modules, "torch", None)   # makes `import torch` fail
  (tmp_path / "w.pth").write_bytes(b"")
  with pytest.raises(ValueError, match="needs torch installed"):
    weights.load_state_dict(tmp_path / "w.pth")


@needs_torch
def test_torch_files_load_with_weights_only(tmp_path):
  torch.save({"conv.weight": torch.ones(2, 3, 1, 1), "height": 192, "n": torch.tensor(3)}, tmp_path / "w.pth")
  loaded = weights.load_state_dict(tmp_path / "w.pth")
  assert set(loaded) == {"conv.weight", "n"} and loaded["conv.weight"].shape == (2, 3, 1, 1)


@needs_torch
def test_torch_files_that_are_not_a_flat_state_dict_are_named(tmp_path):
  torch.save({1: torch.zeros(3)}, tmp_path / "ints.pth")
  with pytest.raises(ValueError, match=r"ints.pth': key 1 is a int, expected the parameters' names \(str\)"):
    weights.load_state_dict(tmp_path / "ints.pth")
  torch.save({"state_dict": {"conv.weight": torch.ones(1)}, "epoch": 3}, tmp_path / "nested.pth")
  with pytest.raises(ValueError, match=r"nested.pth' holds no tensor at its top level \(its keys: state_dict, epoch\); "
                                       r"save the state dict itself"):
    weights.load_state_dict(tmp_path / "nested.pth")
  (tmp_path / "random.pth").write_bytes(np.random.default_rng(0).bytes(1000))
  with pytest.raises(ValueError, match="random.pth' (is not a plain torch state dict|is not a readable torch file)"):
    weights.load_state_dict(tmp_path / "random.pth")


def test_a_staged_directory_appears_whole_or_not_at_all(tmp_path):
  from delightmono_jax.weights.checkpoint import staged_directory
  out = tmp_path / "export"
  with pytest.raises(OSError, match="disk full"):
    with staged_directory(out) as staging:
      (staging / "encoder.pth").write_bytes(b"half")
      raise OSError("disk full")
  assert sorted(p.name for p in tmp_path.iterdir()) == []
  with staged_directory(out) as staging:
    (staging / "encoder.pth").write_bytes(b"whole")
    assert not out.exists()
  assert sorted(p.name for p in tmp_path.iterdir()) == ["export"] and (out / "encoder.pth").read_bytes() == b"whole"


def _monodepth2_folder(folder, seed=0):
  """Random Monodepth2-named files (encoder.npz with its metadata, depth, pose_encoder, pose)."""
  folder.mkdir()
  enc = weights.resnet_to_torchvision(_random_like(templates.resnet_template(18), seed))
  pose_enc = weights.resnet_to_torchvision(_random_like(templates.resnet_template(18, 2), seed + 1))
  np.savez(folder / "encoder.npz", height=np.array(192), width=np.array(640), use_stereo=np.array(False),
           **{f"encoder.{k}": v for k, v in enc.items()})
  np.savez(folder / "pose_encoder.npz", **{f"encoder.{k}": v for k, v in pose_enc.items()})
  np.savez(folder / "depth.npz", **weights.depth_decoder_to_monodepth2(
      _random_like(templates.depth_decoder_template(18, (0, 1, 2, 3)), seed + 2)))
  np.savez(folder / "pose.npz", **weights.pose_decoder_to_monodepth2(
      _random_like(templates.pose_decoder_template(18), seed + 3)))
  return enc, pose_enc


@pytest.mark.slow
def test_import_weights_cli_writes_groups_training_can_start_from(tmp_path):
  imagenet = weights.resnet_to_torchvision(_random_like(templates.resnet_template(18), 7))
  np.savez(tmp_path / "resnet18.npz", **imagenet)
  enc, pose_enc = _monodepth2_folder(tmp_path / "md2")
  out = tmp_path / "ckpt"
  assert cli.main(["import-weights", "--encoder", str(tmp_path / "resnet18.npz"), "--monodepth2-dir",
                   str(tmp_path / "md2"), "--out", str(out)]) == 0
  groups = weights.load_variables(out)
  assert set(groups) == {"depth", "pose", "illumination"}
  net = lambda variables: {"params": variables["params"]["encoder"], "batch_stats": variables["batch_stats"]["encoder"]}
  assert _equal(net(groups["depth"]), weights.resnet_from_torchvision(enc, 18))
  assert _equal(net(groups["pose"]), weights.resnet_from_torchvision(pose_enc, 18, 2))
  assert _equal(net(groups["illumination"]), weights.resnet_from_torchvision(imagenet, 18))
  assert groups["illumination"]["params"]["head"]["kernel"].shape == (512, 3)   # initialised, not imported
  init = models.init_variables(models.build_networks(config.ModelConfig()), jax.random.key(0), 64, 64)
  for group in groups:   # same tree and shapes as a freshly initialised network
    assert jax.tree.map(np.shape, groups[group]) == jax.tree.map(np.shape, init[group])
  with pytest.raises(ValueError, match="neither --encoder nor --monodepth2-dir"):
    cli.main(["--debug", "import-weights", "--out", str(tmp_path / "other")])
  with pytest.raises(ValueError, match="already exists"):
    cli.main(["--debug", "import-weights", "--encoder", str(tmp_path / "resnet18.npz"), "--out", str(out)])


# ------------------------------------------------------------------------------------- torch references

def _torch_resnet(num_layers, num_input_images=1):
  """A torchvision-layout ResNet written with torch.nn layers; forward -> the 5 feature maps (Monodepth2)."""
  tnn = torch.nn
  bottleneck, blocks = models.resnet.ARCHITECTURES[num_layers]
  expansion = 4 if bottleneck else 1

  class Block(tnn.Module):
    def __init__(self, inplanes, planes, stride):
      super().__init__()
      specs = ([(inplanes, planes, 1, 1), (planes, planes, 3, stride), (planes, 4 * planes, 1, 1)] if bottleneck
               else [(inplanes, planes, 3, stride), (planes, planes, 3, 1)])
      self.n = len(specs)
      for i, (cin, cout, k, s) in enumerate(specs, start=1):
        setattr(self, f"conv{i}", tnn.Conv2d(cin, cout, k, s, k // 2, bias=False))
        setattr(self, f"bn{i}", tnn.BatchNorm2d(cout))
      out = specs[-1][1]
      self.downsample = (tnn.Sequential(tnn.Conv2d(inplanes, out, 1, stride, bias=False), tnn.BatchNorm2d(out))
                         if stride != 1 or inplanes != out else None)

    def forward(self, x):
      out = x
      for i in range(1, self.n + 1):
        out = getattr(self, f"bn{i}")(getattr(self, f"conv{i}")(out))
        if i < self.n:
          out = torch.relu(out)
      return torch.relu(out + (x if self.downsample is None else self.downsample(x)))

  class ResNet(tnn.Module):
    def __init__(self):
      super().__init__()
      self.conv1 = tnn.Conv2d(3 * num_input_images, 64, 7, 2, 3, bias=False)
      self.bn1 = tnn.BatchNorm2d(64)
      self.maxpool = tnn.MaxPool2d(3, 2, 1)
      inplanes = 64
      for stage, (planes, n) in enumerate(zip((64, 128, 256, 512), blocks), start=1):
        layers = []
        for b in range(n):
          layers.append(Block(inplanes, planes, 2 if stage > 1 and b == 0 else 1))
          inplanes = planes * expansion
        setattr(self, f"layer{stage}", tnn.Sequential(*layers))
      self.fc = tnn.Linear(inplanes, 1000)

    def forward(self, images):
      features = [torch.relu(self.bn1(self.conv1((images - 0.45) / 0.225)))]
      features.append(self.layer1(self.maxpool(features[-1])))
      for stage in (2, 3, 4):
        features.append(getattr(self, f"layer{stage}")(features[-1]))
      return features

  return ResNet()


def _torch_depth_decoder(enc_channels, scales=(0, 1, 2, 3)):
  """Monodepth2's depth decoder with its ModuleList layout ('decoder.{k}')."""
  tnn = torch.nn
  dec = (16, 32, 64, 128, 256)

  def conv3x3(cin, cout):
    module = tnn.Module()
    module.pad, module.conv = tnn.ReflectionPad2d(1), tnn.Conv2d(cin, cout, 3)
    module.forward = lambda x: module.conv(module.pad(x))
    return module

  def conv_block(cin, cout):
    module = tnn.Module()
    module.conv = conv3x3(cin, cout)
    module.forward = lambda x: torch.nn.functional.elu(module.conv(x))
    return module

  convs = collections.OrderedDict()
  for i in range(4, -1, -1):
    convs[("upconv", i, 0)] = conv_block(enc_channels[-1] if i == 4 else dec[i + 1], dec[i])
    convs[("upconv", i, 1)] = conv_block(dec[i] + (enc_channels[i - 1] if i > 0 else 0), dec[i])
  for s in scales:
    convs[("dispconv", s)] = conv3x3(dec[s], 1)

  class DepthDecoder(tnn.Module):
    def __init__(self):
      super().__init__()
      self.decoder = tnn.ModuleList(list(convs.values()))

    def forward(self, features):
      outputs, x = {}, features[-1]
      for i in range(4, -1, -1):
        x = torch.nn.functional.interpolate(convs[("upconv", i, 0)](x), scale_factor=2, mode="nearest")
        x = convs[("upconv", i, 1)](torch.cat([x, features[i - 1]], 1) if i > 0 else x)
        if i in scales:
          outputs[i] = torch.sigmoid(convs[("dispconv", i)](x))
      return outputs

  return DepthDecoder()


def _torch_pose_decoder(enc_channels):
  """Monodepth2's pose decoder (num_input_features=1, num_frames_to_predict_for=2), saved as 'net.0..3'."""
  tnn = torch.nn

  class PoseDecoder(tnn.Module):
    def __init__(self):
      super().__init__()
      self.net = tnn.ModuleList([tnn.Conv2d(enc_channels[-1], 256, 1), tnn.Conv2d(256, 256, 3, 1, 1),
                                 tnn.Conv2d(256, 256, 3, 1, 1), tnn.Conv2d(256, 12, 1)])

    def forward(self, last):
      out = torch.relu(self.net[0](last))
      out = torch.relu(self.net[2](torch.relu(self.net[1](out))))
      out = 0.01 * self.net[3](out).mean(3).mean(2).view(-1, 2, 1, 6)
      return out[..., :3], out[..., 3:]

  return PoseDecoder()


def _perturb_batch_norm(module, seed):
  generator = torch.Generator().manual_seed(seed)
  for m in module.modules():
    if isinstance(m, torch.nn.BatchNorm2d):
      for tensor, lo, hi in ((m.running_mean, -0.3, 0.3), (m.running_var, 0.5, 2.0), (m.weight, 0.5, 1.5),
                             (m.bias, -0.3, 0.3)):
        tensor.data = torch.rand(tensor.shape, generator=generator) * (hi - lo) + lo
  return module.eval()


def _numpy_state(module):
  return {k: v.detach().numpy() for k, v in module.state_dict().items()}


def _to_torch_images(images):
  return torch.from_numpy(np.ascontiguousarray(np.transpose(images, (0, 3, 1, 2))))


def _assert_close(ours, reference):
  reference = reference.detach().numpy()
  ours = np.asarray(ours)
  if ours.ndim == 4:
    ours = np.transpose(ours, (0, 3, 1, 2))
  np.testing.assert_allclose(ours, reference, rtol=1e-4, atol=1e-4 * float(np.abs(reference).max()))


def _encoder_variables(variables):
  return {"params": variables["params"]["encoder"], "batch_stats": variables["batch_stats"]["encoder"]}


def _compare_depth_net(num_layers, height, width):
  torch.manual_seed(0)
  encoder = _perturb_batch_norm(_torch_resnet(num_layers), 1)
  decoder = _torch_depth_decoder(models.encoder_channels(num_layers)).eval()
  images = np.random.default_rng(0).uniform(size=(2, height, width, 3)).astype(np.float32)
  with torch.no_grad():
    reference_features = encoder(_to_torch_images(images))
    reference_disps = decoder(reference_features)
  encoder_sd = {f"encoder.{k}": v for k, v in _numpy_state(encoder).items()}   # as Monodepth2 saves it
  variables = weights.depth_net_from_monodepth2(encoder_sd, _numpy_state(decoder))
  features = models.ResNetEncoder(num_layers).apply(_encoder_variables(variables), images, train=False)
  for ours, reference in zip(features, reference_features):
    _assert_close(ours, reference)
  disps = models.DepthNet(num_layers).apply(variables, images, train=False)
  assert sorted(disps) == sorted(reference_disps)
  for s in disps:
    _assert_close(disps[s], reference_disps[s])


@needs_torch
def test_resnet18_and_depth_decoder_match_torch():
  _compare_depth_net(18, 64, 96)


@needs_torch
def test_resnet50_and_depth_decoder_match_torch():
  _compare_depth_net(50, 64, 64)


@needs_torch
def test_resnet_at_size_not_multiple_of_32_matches_torch():
  torch.manual_seed(2)
  encoder = _perturb_batch_norm(_torch_resnet(18), 3)
  images = np.random.default_rng(2).uniform(size=(1, 50, 70, 3)).astype(np.float32)
  with torch.no_grad():
    reference = encoder(_to_torch_images(images))
  variables = weights.resnet_from_torchvision(_numpy_state(encoder), 18)
  for ours, ref in zip(models.ResNetEncoder(18).apply(variables, images, train=False), reference):
    _assert_close(ours, ref)


@needs_torch
def test_resnet_train_mode_matches_torch_batch_statistics():
  torch.manual_seed(4)
  encoder = _perturb_batch_norm(_torch_resnet(18), 5).train()
  # 64x64: layer4 is 2x2, so its BatchNorm sees 8 values per channel (2 would make it ill-conditioned)
  images = np.random.default_rng(4).uniform(size=(2, 64, 64, 3)).astype(np.float32)
  with torch.no_grad():
    reference = encoder(_to_torch_images(images))
  variables = weights.resnet_from_torchvision({k: v for k, v in _numpy_state(encoder).items()}, 18)
  ours, _ = models.ResNetEncoder(18).apply(variables, images, train=True, mutable=["batch_stats"])
  for a, b in zip(ours, reference):
    _assert_close(a, b)


@needs_torch
def test_pose_net_matches_torch_with_imported_imagenet_conv1():
  torch.manual_seed(6)
  imagenet = _perturb_batch_norm(_torch_resnet(18), 7)
  pose_encoder = _perturb_batch_norm(_torch_resnet(18, num_input_images=2), 7)
  state = _numpy_state(imagenet)
  # Monodepth2's pose encoder from ImageNet weights: conv1 = cat([w] * 2, 1) / 2, everything else as is
  pose_encoder.load_state_dict({k: torch.from_numpy(np.concatenate([v] * 2, 1) / 2 if k == "conv1.weight" else v)
                                for k, v in state.items()})
  decoder = _torch_pose_decoder(models.encoder_channels(18)).eval()
  pair = np.random.default_rng(6).uniform(size=(2, 64, 64, 6)).astype(np.float32)
  with torch.no_grad():
    axisangle, translation = decoder(pose_encoder(_to_torch_images(pair))[-1])
  variables = weights.pose_net_from_monodepth2(state, _numpy_state(decoder))   # 3-channel conv1: repeated, halved
  ours = models.PoseNet(18).apply(variables, pair, train=False)
  _assert_close(ours[0], axisangle[:, 0, 0])
  _assert_close(ours[1], translation[:, 0, 0])
