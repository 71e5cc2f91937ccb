"""PyTorch reference of one Monodepth2 training step, benchmarked side by side with the JAX step.

This is the step of the ``monodepth2_r18`` baseline config of ``delightmono_jax`` (docs/losses.md, docs/networks.md),
written in plain PyTorch the way Monodepth2 (Godard et al., ICCV 2019) writes it, so that the JAX step's
throughput is compared against the framework it replaces. It is self-contained (torch only, no torchvision, no
weights: the networks are randomly initialised) and is a benchmark-only dependency; the package never imports it.

The same step as the JAX baseline (docs/conventions.md, docs/losses.md, docs/networks.md):
- Networks: ResNet-18 encoders in torchvision's layout (7x7/2 conv, 3x3/2 max pool, BasicBlocks, BatchNorm eps
  1e-5 and momentum 0.1, i.e. flax's 0.9), input normalised as ``(x - 0.45) / 0.225``; the pose encoder takes
  the two frames of a pair as 6 channels, the earlier frame first. Monodepth2's depth decoder (channels 16, 32,
  64, 128, 256; reflection-padded 3x3 convs + ELU; nearest x2 upsampling; skips; sigmoid disparity at scales
  0-3) and pose decoder (squeeze 1x1, two 3x3, 1x1 to 2 frames x 6, spatial mean, times 0.01; the first frame
  is used).
- Geometry: depth from disparity with min 0.1 and max 100; K in pixels; the pixel grid has its centres at the
  integers; T from Rodrigues' formula, inverted for the earlier frame so that every T maps target to source;
  bilinear warping with border clamping (``grid_sample(padding_mode="border", align_corners=True)``, the same
  as sampling in pixel coordinates).
- Losses: per scale, the disparity is upsampled to full resolution (bilinear, ``align_corners=False``) and
  warped with the full-resolution K; photometric ``0.85 * clip((1 - SSIM) / 2, 0, 1) + 0.15 * L1`` (SSIM with
  reflection pad 1, 3x3 mean, C1 = 0.01^2, C2 = 0.03^2), mean over channels; per-pixel minimum over both warped
  sources and, for automasking, both unwarped sources plus 1e-5 * N(0, 1); edge-aware smoothness of the
  mean-normalised disparity of scale s against the target image at scale s, weight 1e-3 / 2**s; the mean over
  the 4 scales. Frames [0, -1, +1]; the networks see ``images_aug``, the losses use ``images``.
- Optimiser: one Adam (lr 1e-4, betas (0.9, 0.99)) over the depth and pose parameters. One step = forward of
  both networks, the loss, one backward pass, one optimiser update.

As in Monodepth2, the pose encoder runs once per pair (its BatchNorm statistics are updated twice), the target
image pyramid for the smoothness term comes with the batch (Monodepth2's loader makes it; here an antialiased
bilinear resize), and the layout is NCHW. Unlike Monodepth2, the photometric error of the unwarped sources is
computed once rather than once per scale (it does not depend on the scale; fresh noise is drawn per scale).
Height and width must be multiples of 32, as Monodepth2's decoder requires.

Usage: ``python benchmarks/torch_monodepth2.py --batch 12 --height 256 --width 320 --steps 5``.
"""
import argparse
import os
import resource
import statistics
import time

import torch
from torch import nn
import torch.nn.functional as F

FRAME_IDS = (0, -1, 1)
SCALES = (0, 1, 2, 3)
MIN_DEPTH, MAX_DEPTH = 0.1, 100.0
SSIM_WEIGHT = 0.85
SMOOTHNESS_WEIGHT = 1e-3
POSE_SCALE = 0.01
ENCODER_CHANNELS = (64, 64, 128, 256, 512)
DECODER_CHANNELS = (16, 32, 64, 128, 256)


# ----------------------------------------------------------------------------------------------- networks

class BasicBlock(nn.Module):
  """torchvision's ResNet BasicBlock: two 3x3 convs, projection shortcut when the shape changes."""

  def __init__(self, in_channels, channels, stride):
    super().__init__()
    self.conv1 = nn.Conv2d(in_channels, channels, 3, stride, 1, bias=False)
    self.bn1 = nn.BatchNorm2d(channels)
    self.conv2 = nn.Conv2d(channels, channels, 3, 1, 1, bias=False)
    self.bn2 = nn.BatchNorm2d(channels)
    self.downsample = None
    if stride != 1 or in_channels != channels:
      self.downsample = nn.Sequential(nn.Conv2d(in_channels, channels, 1, stride, bias=False),
                                      nn.BatchNorm2d(channels))

  def forward(self, x):
    identity = x if self.downsample is None else self.downsample(x)
    out = F.relu(self.bn1(self.conv1(x)))
    return F.relu(self.bn2(self.conv2(out)) + identity)


class ResNet18Encoder(nn.Module):
  """ResNet-18 features at strides 2, 4, 8, 16, 32 of ``num_input_images`` stacked RGB images.

  [B, 3 * num_input_images, H, W] in [0, 1] -> 5 maps [B, ENCODER_CHANNELS[i], H / 2^(i+1), W / 2^(i+1)].
  """

  def __init__(self, num_input_images=1):
    super().__init__()
    self.conv1 = nn.Conv2d(3 * num_input_images, 64, 7, 2, 3, bias=False)
    self.bn1 = nn.BatchNorm2d(64)
    self.maxpool = nn.MaxPool2d(3, 2, 1)
    stages, in_channels = [], 64
    for channels, stride in zip(ENCODER_CHANNELS[1:], (1, 2, 2, 2)):
      stages.append(nn.Sequential(BasicBlock(in_channels, channels, stride), BasicBlock(channels, channels, 1)))
      in_channels = channels
    self.layer1, self.layer2, self.layer3, self.layer4 = stages
    for m in self.modules():  # torchvision's initialisation
      if isinstance(m, nn.Conv2d):
        nn.init.kaiming_normal_(m.weight, mode="fan_out", nonlinearity="relu")
      elif isinstance(m, nn.BatchNorm2d):
        nn.init.ones_(m.weight)
        nn.init.zeros_(m.bias)

  def forward(self, images):
    x = (images - 0.45) / 0.225
    features = [F.relu(self.bn1(self.conv1(x)))]
    features.append(self.layer1(self.maxpool(features[-1])))
    for layer in (self.layer2, self.layer3, self.layer4):
      features.append(layer(features[-1]))
    return features


class ConvBlock(nn.Module):
  """Reflection pad 1, 3x3 conv, ELU (``elu=False``: no activation, for the disparity heads)."""

  def __init__(self, in_channels, out_channels, elu=True):
    super().__init__()
    self.conv = nn.Conv2d(in_channels, out_channels, 3)
    self.elu = elu

  def forward(self, x):
    x = self.conv(F.pad(x, (1, 1, 1, 1), mode="reflect"))
    return F.elu(x) if self.elu else x


class DepthDecoder(nn.Module):
  """Monodepth2's decoder: encoder features -> {scale: sigmoid disparity [B, 1, H / 2^s, W / 2^s]}."""

  def __init__(self):
    super().__init__()
    self.upconv0 = nn.ModuleList()
    self.upconv1 = nn.ModuleList()
    for i in range(5):
      in_channels = ENCODER_CHANNELS[-1] if i == 4 else DECODER_CHANNELS[i + 1]
      self.upconv0.append(ConvBlock(in_channels, DECODER_CHANNELS[i]))
      skip = ENCODER_CHANNELS[i - 1] if i > 0 else 0
      self.upconv1.append(ConvBlock(DECODER_CHANNELS[i] + skip, DECODER_CHANNELS[i]))
    self.dispconv = nn.ModuleList(ConvBlock(DECODER_CHANNELS[s], 1, elu=False) for s in SCALES)

  def forward(self, features):
    outputs = {}
    x = features[-1]
    for i in range(4, -1, -1):
      x = [F.interpolate(self.upconv0[i](x), scale_factor=2, mode="nearest")]
      if i > 0:
        x.append(features[i - 1])
      x = self.upconv1[i](torch.cat(x, 1))
      if i in SCALES:
        outputs[i] = torch.sigmoid(self.dispconv[i](x))
    return outputs


class PoseDecoder(nn.Module):
  """Monodepth2's pose decoder for one pair, 2 frames predicted: -> (axisangle [B, 2, 3], translation [B, 2, 3])."""

  def __init__(self, frames=2):
    super().__init__()
    self.frames = frames
    self.squeeze = nn.Conv2d(ENCODER_CHANNELS[-1], 256, 1)
    self.pose_0 = nn.Conv2d(256, 256, 3, 1, 1)
    self.pose_1 = nn.Conv2d(256, 256, 3, 1, 1)
    self.pose_2 = nn.Conv2d(256, 6 * frames, 1)

  def forward(self, features):
    x = F.relu(self.squeeze(features[-1]))
    x = F.relu(self.pose_0(x))
    x = F.relu(self.pose_1(x))
    x = self.pose_2(x).mean(3).mean(2)
    x = POSE_SCALE * x.view(-1, self.frames, 6)
    return x[..., :3], x[..., 3:]


# ----------------------------------------------------------------------------------------------- geometry

def disp_to_depth(sigmoid_disp):
  """Sigmoid output -> depth, with disparity in [1 / MAX_DEPTH, 1 / MIN_DEPTH]."""
  min_disp, max_disp = 1 / MAX_DEPTH, 1 / MIN_DEPTH
  return 1 / (min_disp + (max_disp - min_disp) * sigmoid_disp)


def rot_from_axisangle(axisangle):
  """Rodrigues' formula: [B, 3] -> [B, 4, 4] homogeneous rotation."""
  angle = torch.linalg.norm(axisangle, dim=-1, keepdim=True)
  x, y, z = (axisangle / (angle + 1e-7)).unbind(-1)
  ca, sa = torch.cos(angle[:, 0]), torch.sin(angle[:, 0])
  c = 1 - ca
  zero, one = torch.zeros_like(x), torch.ones_like(x)
  rows = [[x * x * c + ca, x * y * c - z * sa, z * x * c + y * sa, zero],
          [x * y * c + z * sa, y * y * c + ca, y * z * c - x * sa, zero],
          [z * x * c - y * sa, y * z * c + x * sa, z * z * c + ca, zero],
          [zero, zero, zero, one]]
  return torch.stack([torch.stack(row, -1) for row in rows], -2)


def transformation_from_parameters(axisangle, translation, invert=False, rodrigues=rot_from_axisangle):
  """[B, 3], [B, 3] -> T [B, 4, 4] = [R | t]; ``invert``: R^T [I | -t], the inverse transform. ``rodrigues``:
  axis-angle [B, 3] -> homogeneous rotation [B, 4, 4]."""
  rotation = rodrigues(axisangle)
  if invert:
    rotation, translation = rotation.transpose(1, 2), -translation
  shift = torch.eye(4, dtype=translation.dtype, device=translation.device).repeat(len(translation), 1, 1)
  shift[:, :3, 3] = translation
  return rotation @ shift if invert else shift @ rotation


class Warper(nn.Module):
  """Monodepth2's BackprojectDepth + Project3D + grid_sample at one resolution; K [B, 4, 4] in pixels."""

  def __init__(self, height, width):
    super().__init__()
    self.height, self.width = height, width
    v, u = torch.meshgrid(torch.arange(height, dtype=torch.float32), torch.arange(width, dtype=torch.float32),
                          indexing="ij")
    self.register_buffer("pixels", torch.stack([u.flatten(), v.flatten(), torch.ones(height * width)], 0))

  def forward(self, source, depth, T, K, inv_K):
    """source [B, C, H, W], depth [B, 1, H, W], T target-to-source -> source warped into the target view."""
    b = depth.shape[0]
    points = depth.view(b, 1, -1) * (inv_K[:, :3, :3] @ self.pixels)
    points = torch.cat([points, torch.ones_like(points[:, :1])], 1)
    camera = (K @ T)[:, :3, :] @ points
    uv = camera[:, :2] / (camera[:, 2:3] + 1e-7)
    scale = torch.tensor([self.width - 1, self.height - 1], dtype=uv.dtype, device=uv.device).view(1, 2, 1)
    grid = (2 * uv / scale - 1).view(b, 2, self.height, self.width).permute(0, 2, 3, 1)
    return F.grid_sample(source, grid, padding_mode="border", align_corners=True)


# ----------------------------------------------------------------------------------------------- losses

def ssim_loss(x, y):
  """clip((1 - SSIM) / 2, 0, 1) per pixel and channel, SSIM over reflection-padded 3x3 windows."""
  c1, c2 = 0.01 ** 2, 0.03 ** 2
  x, y = F.pad(x, (1, 1, 1, 1), mode="reflect"), F.pad(y, (1, 1, 1, 1), mode="reflect")
  mu_x, mu_y = F.avg_pool2d(x, 3, 1), F.avg_pool2d(y, 3, 1)
  sigma_x = F.avg_pool2d(x * x, 3, 1) - mu_x ** 2
  sigma_y = F.avg_pool2d(y * y, 3, 1) - mu_y ** 2
  sigma_xy = F.avg_pool2d(x * y, 3, 1) - mu_x * mu_y
  numerator = (2 * mu_x * mu_y + c1) * (2 * sigma_xy + c2)
  denominator = (mu_x ** 2 + mu_y ** 2 + c1) * (sigma_x + sigma_y + c2)
  return torch.clamp((1 - numerator / denominator) / 2, 0, 1)


def photometric_error(pred, target):
  """[B, 3, H, W] x 2 -> [B, 1, H, W]."""
  l1 = (target - pred).abs().mean(1, True)
  return SSIM_WEIGHT * ssim_loss(pred, target).mean(1, True) + (1 - SSIM_WEIGHT) * l1


def smoothness_loss(disp, image):
  """Edge-aware first-order smoothness of disp [B, 1, h, w] against image [B, 3, h, w]."""
  grad_disp_x = (disp[:, :, :, :-1] - disp[:, :, :, 1:]).abs()
  grad_disp_y = (disp[:, :, :-1, :] - disp[:, :, 1:, :]).abs()
  grad_image_x = (image[:, :, :, :-1] - image[:, :, :, 1:]).abs().mean(1, True)
  grad_image_y = (image[:, :, :-1, :] - image[:, :, 1:, :]).abs().mean(1, True)
  return (grad_disp_x * torch.exp(-grad_image_x)).mean() + (grad_disp_y * torch.exp(-grad_image_y)).mean()


def normalised_smoothness(disp, image):
  """:func:`smoothness_loss` of the disparity divided by its mean per image (Monodepth2)."""
  return smoothness_loss(disp / (disp.mean((2, 3), keepdim=True) + 1e-7), image)


def min_reprojection(reprojection, identity, noise):
  """Mean over pixels of the per-pixel minimum over the warped sources' errors ``reprojection [B, S, H, W]`` and,
  for automasking, the unwarped sources' ``identity [B, S, H, W]`` plus ``1e-5 * noise`` (tie-breaking)."""
  return torch.cat([identity + 1e-5 * noise, reprojection], 1).min(1).values.mean()


def full_resolution_depth(disp, size):
  """The depth of one scale's sigmoid disparity upsampled bilinearly to ``size`` (the losses' resolution)."""
  return disp_to_depth(F.interpolate(disp, size=size, mode="bilinear", align_corners=False))


# ----------------------------------------------------------------------------------------------- the step

class Monodepth2(nn.Module):
  """Depth and pose networks and the Monodepth2 loss of one batch."""

  def __init__(self, height, width):
    super().__init__()
    self.depth_encoder = ResNet18Encoder(1)
    self.depth_decoder = DepthDecoder()
    self.pose_encoder = ResNet18Encoder(2)
    self.pose_decoder = PoseDecoder()
    self.warp = Warper(height, width)

  def poses(self, images_aug):
    """{frame: T_target_to_source [B, 4, 4]} from pairs in temporal order."""
    target = images_aug[:, 0]
    poses = {}
    for i, frame in enumerate(FRAME_IDS[1:], start=1):
      pair = (images_aug[:, i], target) if frame < 0 else (target, images_aug[:, i])
      axisangle, translation = self.pose_decoder(self.pose_encoder(torch.cat(pair, 1)))
      poses[frame] = transformation_from_parameters(axisangle[:, 0], translation[:, 0], invert=frame < 0)
    return poses

  def forward(self, batch):
    """batch: images, images_aug [B, 3 frames, 3, H, W]; K, inv_K [B, 4, 4]; pyramid {s: [B, 3, H/2^s, W/2^s]}."""
    images, K, inv_K = batch["images"], batch["K"], batch["inv_K"]
    disps = self.depth_decoder(self.depth_encoder(batch["images_aug"][:, 0]))
    poses = self.poses(batch["images_aug"])
    target = images[:, 0]
    sources = [images[:, i] for i in range(1, len(FRAME_IDS))]
    identity = torch.cat([photometric_error(source, target) for source in sources], 1)
    total = 0
    for s in SCALES:
      depth = full_resolution_depth(disps[s], target.shape[-2:])
      reprojection = torch.cat([
          photometric_error(self.warp(source, depth, poses[frame], K, inv_K), target)
          for frame, source in zip(FRAME_IDS[1:], sources)], 1)
      total = total + min_reprojection(reprojection, identity, torch.randn_like(identity))
      total = total + SMOOTHNESS_WEIGHT / 2 ** s * normalised_smoothness(disps[s], batch["pyramid"][s])
    return total / len(SCALES)


def random_batch(batch_size, height, width, device):
  """A fixed batch of smooth random images (low-frequency noise) with SCARED-like intrinsics."""
  frames = len(FRAME_IDS)
  coarse = torch.rand(batch_size * frames, 3, max(height // 8, 1), max(width // 8, 1))
  images = F.interpolate(coarse, size=(height, width), mode="bilinear", align_corners=False)
  images = images.view(batch_size, frames, 3, height, width)
  K = torch.eye(4).repeat(batch_size, 1, 1)
  K[:, 0, 0], K[:, 0, 2] = 0.82 * width, 0.5 * width
  K[:, 1, 1], K[:, 1, 2] = 1.02 * height, 0.5 * height
  target = images[:, 0]
  pyramid = {s: F.interpolate(target, size=(height // 2 ** s, width // 2 ** s), mode="bilinear",
                              align_corners=False, antialias=True) if s else target for s in SCALES}
  batch = {"images": images, "images_aug": images.clone(), "K": K, "inv_K": torch.linalg.inv(K),
           "pyramid": pyramid}
  return {k: ({s: p.to(device) for s, p in v.items()} if k == "pyramid" else v.to(device))
          for k, v in batch.items()}


def build(batch_size, height, width, device="cpu"):
  """-> (step_fn, batch); ``step_fn()`` runs one training step on ``batch`` and returns the loss (a float)."""
  if height % 32 or width % 32:
    raise ValueError(f"height and width must be multiples of 32 (ResNet stride), got {height}x{width}")
  if batch_size < 1:
    raise ValueError(f"batch_size must be >= 1, got {batch_size}")
  torch.manual_seed(0)
  model = Monodepth2(height, width).to(device).train()
  optimizer = torch.optim.Adam(model.parameters(), lr=1e-4, betas=(0.9, 0.99))
  batch = random_batch(batch_size, height, width, device)

  def step_fn():
    optimizer.zero_grad()
    loss = model(batch)
    loss.backward()
    optimizer.step()
    return loss.item()  # also synchronises an accelerator, so wall-clock timing of step_fn is exact

  return step_fn, batch


def cli_parser(description):
  """The flags of a torch step benchmark: batch, size, timed and warm-up steps, threads, device."""
  parser = argparse.ArgumentParser(description=description)
  parser.add_argument("--batch", type=int, default=12)
  parser.add_argument("--height", type=int, default=256)
  parser.add_argument("--width", type=int, default=320)
  parser.add_argument("--steps", type=int, default=10, help="timed steps")
  parser.add_argument("--warmup", type=int, default=2, help="untimed steps first")
  parser.add_argument("--threads", type=int, default=os.cpu_count(), help="torch intra-op threads")
  parser.add_argument("--device", default="cpu")
  return parser


def parse_cli(parser):
  """Parses and checks the flags of :func:`cli_parser` and sets torch's threads (before anything is built)."""
  args = parser.parse_args()
  if args.steps < 1:
    raise ValueError(f"--steps must be >= 1, got {args.steps}")
  torch.set_num_threads(args.threads)
  return args


def run_cli(args, name, step_fn):
  """Runs ``step_fn`` ``args.warmup`` times, then times ``args.steps`` calls and prints the rates."""
  for _ in range(args.warmup):
    step_fn()
  times = []
  for _ in range(args.steps):
    start = time.perf_counter()
    loss = step_fn()
    times.append(time.perf_counter() - start)
  median, mean = statistics.median(times), statistics.fmean(times)
  peak_rss_mib = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # KiB on Linux
  print(f"torch {torch.__version__} {name} step, {args.device}, {torch.get_num_threads()} threads, "
        f"batch {args.batch}, {args.height}x{args.width}, {args.steps} steps after {args.warmup} warmup")
  print(f"  {args.batch / median:.2f} images/s, {1e3 * median:.1f} ms/step median (mean {1e3 * mean:.1f}, "
        f"min {1e3 * min(times):.1f}), peak RSS {peak_rss_mib:.0f} MiB, last loss {loss:.5f}")


def main():
  args = parse_cli(cli_parser(__doc__.split("\n")[0]))
  step_fn, _ = build(args.batch, args.height, args.width, args.device)
  run_cli(args, "monodepth2", step_fn)


if __name__ == "__main__":
  main()
