"""Flax Linen modules: the four networks of DeLightMono and their parts."""
from delightmono_jax.models.depth_decoder import DepthDecoder
from delightmono_jax.models.depth_net import DepthNet
from delightmono_jax.models.illumination_net import IlluminationNet
from delightmono_jax.models.networks import GROUPS, Networks, build_networks, init_variables
from delightmono_jax.models.pose_decoder import PoseDecoder
from delightmono_jax.models.pose_net import PoseNet
from delightmono_jax.models.reflectance_net import ReflectanceNet
from delightmono_jax.models.resnet import ResNetEncoder, encoder_channels
from delightmono_jax.models.vit import VisionTransformer
from delightmono_jax.models.vit_depth_net import DepthAnything, ViTDepthNet

__all__ = ["DepthAnything", "DepthDecoder", "DepthNet", "GROUPS", "IlluminationNet", "Networks", "PoseDecoder",
           "PoseNet", "ReflectanceNet", "ResNetEncoder", "ViTDepthNet", "VisionTransformer", "build_networks",
           "encoder_channels", "init_variables"]
