"""Monodepth2 checkpoints: ``encoder.pth``, ``depth.pth``, ``pose_encoder.pth``, ``pose.pth``.

Its depth decoder saves ``nn.ModuleList(convs.values())`` as ``decoder.{k}``: k = 0..9 for
(upconv, i, j) with i = 4..0 and j = 0, 1 (a ConvBlock: ``decoder.{k}.conv.conv.*``), then one dispconv per scale
in the order of ``scales`` (``decoder.{10+n}.conv.*``). Its pose decoder saves squeeze, (pose, 0..2) as
``net.0..3``. Encoders are torchvision ResNets under ``encoder.``, plus metadata (height, width, use_stereo) in
``encoder.pth``.
"""
from typing import Mapping

import numpy as np

from delightmono_jax.models.resnet import encoder_channels
from delightmono_jax.weights import convert
from delightmono_jax.weights.templates import depth_decoder_template, pose_decoder_template
from delightmono_jax.weights.torchvision import infer_num_layers, resnet_from_torchvision, resnet_to_torchvision

_ENCODER_PREFIX = "encoder."
_ENCODER_METADATA = ("height", "width", "use_stereo")
_POSE_NAMES = {"squeeze": "net.0", "pose_0": "net.1", "pose_1": "net.2", "pose_2": "net.3"}


def _depth_names(scales) -> dict[str, str]:
  convs = [f"upconv_{i}_{j}" for i in range(4, -1, -1) for j in (0, 1)] + [f"dispconv_{s}" for s in scales]
  return {name: f"decoder.{k}" for k, name in enumerate(convs)}


def _renamer(names: dict[str, str]) -> convert.TorchName:
  return lambda path: ".".join((names[path[0]],) + path[1:])


def depth_decoder_from_monodepth2(state_dict: Mapping[str, np.ndarray], num_layers: int = 18,
                                  scales: tuple[int, ...] = (0, 1, 2, 3)) -> dict:
  """``depth.pth`` -> DepthDecoder variables ``{'params'}`` (encoder of ``num_layers`` fixes the input widths)."""
  return convert.from_torch(state_dict, depth_decoder_template(num_layers, scales), _renamer(_depth_names(scales)),
                            f"Monodepth2 depth decoder (ResNet-{num_layers}, scales {tuple(scales)})")


def depth_decoder_to_monodepth2(variables: Mapping, scales: tuple[int, ...] = (0, 1, 2, 3)) -> dict[str, np.ndarray]:
  return convert.to_torch(variables, _renamer(_depth_names(scales)))


def pose_decoder_from_monodepth2(state_dict: Mapping[str, np.ndarray], num_layers: int = 18) -> dict:
  """``pose.pth`` (num_input_features=1, num_frames_to_predict_for=2) -> PoseDecoder variables ``{'params'}``."""
  return convert.from_torch(state_dict, pose_decoder_template(num_layers), _renamer(_POSE_NAMES),
                            f"Monodepth2 pose decoder (ResNet-{num_layers})")


def pose_decoder_to_monodepth2(variables: Mapping) -> dict[str, np.ndarray]:
  return convert.to_torch(variables, _renamer(_POSE_NAMES))


def encoder_state_dict(state_dict: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
  """Monodepth2 ``encoder.pth``/``pose_encoder.pth`` -> torchvision names (prefix and metadata dropped)."""
  return {k[len(_ENCODER_PREFIX):] if k.startswith(_ENCODER_PREFIX) else k: v
          for k, v in state_dict.items() if k not in _ENCODER_METADATA}


def _net(encoder, decoder) -> dict:
  return {"params": {"encoder": encoder["params"], "decoder": decoder["params"]},
          "batch_stats": {"encoder": encoder["batch_stats"]}}


def depth_net_from_monodepth2(encoder_sd: Mapping[str, np.ndarray], depth_sd: Mapping[str, np.ndarray],
                              scales: tuple[int, ...] = (0, 1, 2, 3)) -> dict:
  """``encoder.pth`` + ``depth.pth`` -> DepthNet variables; the ResNet depth is read from the encoder."""
  encoder_sd = encoder_state_dict(encoder_sd)
  num_layers = infer_num_layers(encoder_sd)
  return _net(resnet_from_torchvision(encoder_sd, num_layers),
              depth_decoder_from_monodepth2(depth_sd, num_layers, scales))


def pose_net_from_monodepth2(pose_encoder_sd: Mapping[str, np.ndarray], pose_sd: Mapping[str, np.ndarray]) -> dict:
  """``pose_encoder.pth`` + ``pose.pth`` -> PoseNet variables."""
  encoder_sd = encoder_state_dict(pose_encoder_sd)
  num_layers = infer_num_layers(encoder_sd)
  return _net(resnet_from_torchvision(encoder_sd, num_layers, num_input_images=2),
              pose_decoder_from_monodepth2(pose_sd, num_layers))


def _encoder_to_monodepth2(encoder: Mapping) -> dict[str, np.ndarray]:
  """ResNetEncoder variables -> Monodepth2's ``encoder.*`` names, with torchvision's classifier as zeros (Monodepth2
  never runs it, but its ``test_simple.py`` loads the encoder strictly)."""
  state_dict = resnet_to_torchvision(encoder)
  features = encoder_channels(infer_num_layers(state_dict))[-1]
  state_dict.update({"fc.weight": np.zeros((1000, features), np.float32), "fc.bias": np.zeros((1000,), np.float32)})
  return {_ENCODER_PREFIX + k: v for k, v in state_dict.items()}


def _parts(variables: Mapping, part: str) -> dict:
  return {"params": variables["params"][part],
          **({"batch_stats": variables["batch_stats"][part]} if part in variables.get("batch_stats", {}) else {})}


def depth_net_to_monodepth2(variables: Mapping, height: int, width: int,
                            scales: tuple[int, ...] = (0, 1, 2, 3)) -> dict[str, dict]:
  """DepthNet variables -> {"encoder": encoder.pth's state dict (with its height/width/use_stereo metadata; height and
  width the training resolution, which Monodepth2's ``test_simple.py`` resizes to), "depth": depth.pth's}."""
  encoder = _encoder_to_monodepth2(_parts(variables, "encoder"))
  encoder.update(height=int(height), width=int(width), use_stereo=False)
  return {"encoder": encoder, "depth": depth_decoder_to_monodepth2(_parts(variables, "decoder"), scales)}


def pose_net_to_monodepth2(variables: Mapping) -> dict[str, dict]:
  """PoseNet variables -> {"pose_encoder": pose_encoder.pth's state dict, "pose": pose.pth's}."""
  return {"pose_encoder": _encoder_to_monodepth2(_parts(variables, "encoder")),
          "pose": pose_decoder_to_monodepth2(_parts(variables, "decoder"))}
