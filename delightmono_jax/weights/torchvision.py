"""torchvision ResNet state dicts (``conv1.weight``, ``layer1.0.bn1.running_mean``, ...) <-> ResNetEncoder."""
import re
from typing import Mapping

import numpy as np

from delightmono_jax.models.resnet import check_num_layers
from delightmono_jax.weights import convert
from delightmono_jax.weights.templates import resnet_template


def _torch_name(path: tuple[str, ...]) -> str:
  # layer1_0 / downsample_0  <->  layer1.0 / downsample.0
  return ".".join(name.replace("_", ".") for name in path)


def _is_classifier(key: str) -> bool:
  return key.startswith("fc.")


def infer_num_layers(state_dict: Mapping[str, np.ndarray]) -> int:
  """18, 34 or 50 from the block structure of a torchvision ResNet state dict."""
  blocks = {int(m.group(1)) for k in state_dict if (m := re.match(r"layer3\.(\d+)\.", k))}
  bottleneck = "layer1.0.conv3.weight" in state_dict
  layers = {(False, 2): 18, (False, 6): 34, (True, 6): 50}.get((bottleneck, len(blocks)))
  if layers is None:
    raise ValueError(f"not a torchvision ResNet-18/34/50 state dict: layer3 has {len(blocks)} blocks, "
                     f"{'bottleneck' if bottleneck else 'basic'} blocks (expected 2 basic, 6 basic or 6 bottleneck)")
  return layers


def resnet_from_torchvision(state_dict: Mapping[str, np.ndarray], num_layers: int,
                            num_input_images: int = 1) -> dict:
  """torchvision ResNet state dict -> ResNetEncoder variables ``{'params', 'batch_stats'}``; ``fc.*`` ignored.

  With ``num_input_images`` > 1 a 3-channel ``conv1.weight`` (ImageNet) is repeated along its input channels
  and divided by ``num_input_images``, as Monodepth2 builds its pose encoder; a conv1 that already has
  ``3 * num_input_images`` channels (Monodepth2's pose_encoder.pth) is taken as it is.
  """
  check_num_layers(num_layers)
  state_dict = dict(state_dict)
  conv1 = state_dict.get("conv1.weight")
  if num_input_images > 1 and conv1 is not None and np.shape(conv1)[1] == 3:
    state_dict["conv1.weight"] = np.concatenate([np.asarray(conv1)] * num_input_images, axis=1) / num_input_images
  return convert.from_torch(state_dict, resnet_template(num_layers, num_input_images), _torch_name,
                            f"torchvision ResNet-{num_layers} ({num_input_images} input image(s))",
                            ignore=_is_classifier)


def resnet_to_torchvision(variables: Mapping) -> dict[str, np.ndarray]:
  """ResNetEncoder variables -> torchvision names (without ``fc.*``)."""
  return convert.to_torch(variables, _torch_name)
