"""Weights users bring: torch-named state dicts <-> Flax variables, files, and orbax checkpoints of groups."""
from delightmono_jax.weights.checkpoint import load_variables, save_variables
from delightmono_jax.weights.convert import from_torch, to_torch
from delightmono_jax.weights.files import load_state_dict
from delightmono_jax.weights.monodepth2 import (depth_decoder_from_monodepth2, depth_decoder_to_monodepth2,
                                                depth_net_from_monodepth2, encoder_state_dict,
                                                pose_decoder_from_monodepth2, pose_decoder_to_monodepth2,
                                                pose_net_from_monodepth2)
from delightmono_jax.weights.torchvision import infer_num_layers, resnet_from_torchvision, resnet_to_torchvision

__all__ = ["depth_decoder_from_monodepth2", "depth_decoder_to_monodepth2", "depth_net_from_monodepth2",
           "encoder_state_dict", "from_torch", "infer_num_layers", "load_state_dict", "load_variables",
           "pose_decoder_from_monodepth2", "pose_decoder_to_monodepth2", "pose_net_from_monodepth2",
           "resnet_from_torchvision", "resnet_to_torchvision", "save_variables", "to_torch"]
