"""DeLightMono with the Monodepth2 ResNet-18 base: the paper's full model (Tab. "Ablations" row 6), every value
stated. The other experiments start from this file and change what they name.

Paper, implementation details: Adam (0.9, 0.99), learning rate 1e-4 multiplied by 0.3 every 10 epochs, 30 epochs,
batch 12, 320x256, flip and colour jitter; frames t-1, t, t+1; the four DeLightMono terms with weight 1, SSIM 0.85,
smoothness 1e-3; attenuation beta 0.2 (docs/losses.md; the choices the paper leaves open: docs/open_choices.md).
"""
from delightmono_jax import config


def get_config() -> config.Config:
  return config.Config(
      name="delightmono_r18",
      model=config.ModelConfig(depth_layers=18, pose_layers=18, illumination_layers=18, scales=(0, 1, 2, 3),
                               min_depth=0.1, reflectance_channels=64, reflectance_layers=5),
      loss=config.LossConfig(use_pe_image=True, use_smoothness=True, use_pe_reflectance=True, use_degradation=True,
                             use_reconstruction=True, use_ratio=True,
                             w_pe_image=1.0, w_smoothness=1e-3, w_pe_reflectance=1.0, w_degradation=1.0,
                             w_reconstruction=1.0, w_ratio=1.0, ssim_weight=0.85, automask=True, beta=0.2,
                             ratio_hi=95.0, ratio_lo=20.0),
      optim=config.OptimConfig(learning_rate=1e-4, b1=0.9, b2=0.99, decay_factor=0.3, decay_every_epochs=10),
      data=config.DataConfig(height=256, width=320, frame_offsets=(0, -1, 1), augment=True),
      train=config.TrainConfig(batch_size=12, epochs=30))
