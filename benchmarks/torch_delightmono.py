"""PyTorch reference of one DeLightMono training step, benchmarked side by side with the JAX step.

This is the step of the ``delightmono_r18`` config of ``delightmono_jax`` (docs/losses.md, docs/networks.md) in
plain PyTorch, in the two ways a PyTorch user can route each parameter group's own gradient:

- ``per-group``: one forward graph without routing, then one ``torch.autograd.grad(group_loss, group_params,
  retain_graph=True)`` per parameter group, as the paper's formulation (Eq. "overall") reads: four backward passes
  over the shared graph.
- ``detach``: ``detach()`` at the two crossings where a term reads another group's output without being that
  group's loss (``R`` in ``L_pe^R``, ``D`` in ``L_rec``) and one ``backward()`` of the summed loss, as the JAX step
  routes with ``stop_gradient``.

Both give every group exactly the gradient of its own loss (``tests/test_torch_delightmono.py`` checks both against
the JAX step's):

  depth: L_pe^I + L_pe^R + L_dg + 1e-3 * smoothness      pose: L_pe^I + L_pe^R
  reflectance: L_rec                                     illumination: L_rec + L_ratio

The step, with the config's defaults for every open choice (docs/open_choices.md):
- Networks: the depth and pose networks, warping, SSIM, photometric error, min-reprojection with automask and
  smoothness of ``benchmarks/torch_monodepth2.py``; the reflectance net (RetinexNet's decomposition net:
  ``concat(max_c I, I)``, 9x9 conv, 5 x (3x3 conv + ReLU), 3x3 conv to 3, sigmoid, replicate padding, 64 channels)
  and the illumination net (ResNet-18 encoder, global average pool of the deepest features, linear to 3).
- Forward: the depth, reflectance and illumination nets on the jittered target, the pose net once on the pairs
  of both sources (one batch: its BatchNorm statistics are over both pairs), the sources' reflectances without
  gradient (no term trains the reflectance net through them). Light field ``(1 + sqrt(|p - c|^2 + 1e-8))^-theta``
  with ``theta = softplus(a)``, centre ``sigmoid(b)`` in frame fractions, distances in units of the width.
  ``D`` is the finest scale's full-resolution depth; attenuation ``exp(-0.2 * D / mean(D))``. The degraded target
  ``clip(I_aug * L * A, 0, 1)`` carries no gradient; the depth net runs on it in training mode without updating
  its BatchNorm statistics.
- Terms (the losses read the un-jittered frames): ``L_pe^I`` and ``L_pe^R`` (reflectances warped with the same
  depth and pose) as Monodepth2's loss over 4 scales upsampled to full resolution; smoothness against the target
  box-downsampled (area mean) to each scale, weight 1e-3 / 2**s; ``L_rec`` the photometric error of ``R * L * A``
  against the target; ``L_ratio = |p95/p20(grey I) - p95/p20(L)|`` (eps 1e-3, linear interpolation) averaged
  over the batch; ``L_dg = |detach(disp_s) - disp_degraded_s|`` averaged over the 4 scales. Weights 1.
- Optimiser: one Adam (lr 1e-4, betas (0.9, 0.99)) per parameter group.

Where it differs from the JAX step: no finiteness guard (JAX keeps the old state on a non-finite step), a constant
learning rate (JAX's staircase decay is 1e-4 for the first 10 epochs), NCHW float batches (JAX converts uint8 on
the device), Monodepth2's ``grid_sample`` warping (normalised coordinates, ``z + 1e-7``: equal to JAX's pixel-space
sampling to ~1e-6), the image and its reflectance warped in one ``grid_sample`` call, and at an exact tie of the
minimum torch's gradient goes to one candidate where JAX's is split. Rodrigues' formula is the JAX step's, not
Monodepth2's. The automask noise comes from torch's generator unless ``noise`` is given (the test passes JAX's).
Height and width must be multiples of 32.

Usage: ``python -m benchmarks.torch_delightmono --variant detach --batch 12 --height 256 --width 320 --steps 5``.
"""
import contextlib

import torch
from torch import nn
import torch.nn.functional as F

from benchmarks import torch_monodepth2 as md2

VARIANTS = ("per-group", "detach")
BETA = 0.2               # attenuation exp(-BETA * D / mean(D))
RATIO_PERCENTILES = (95.0, 20.0)
RATIO_EPS = 1e-3
LIGHT_EPS = 1e-8


# ----------------------------------------------------------------------------------------------- networks

class ReflectanceNet(nn.Module):
  """RetinexNet's decomposition net, reflectance only: [B, 3, H, W] in [0, 1] -> R [B, 3, H, W] in (0, 1)."""

  def __init__(self, channels=64, num_layers=5):
    super().__init__()
    self.conv0 = nn.Conv2d(4, channels, 9, padding=4, padding_mode="replicate")
    self.convs = nn.ModuleList(nn.Conv2d(channels, channels, 3, padding=1, padding_mode="replicate")
                               for _ in range(num_layers))
    self.recon = nn.Conv2d(channels, 3, 3, padding=1, padding_mode="replicate")

  def forward(self, images):
    x = self.conv0(torch.cat([images.amax(1, keepdim=True), images], 1))
    for conv in self.convs:
      x = F.relu(conv(x))
    return torch.sigmoid(self.recon(x))


class IlluminationNet(nn.Module):
  """ResNet-18, global average pool of the deepest features, linear: [B, 3, H, W] -> raw (a, bx, by) [B, 3]."""

  def __init__(self):
    super().__init__()
    self.encoder = md2.ResNet18Encoder(1)
    self.head = nn.Linear(md2.ENCODER_CHANNELS[-1], 3)

  def forward(self, images):
    return self.head(self.encoder(images)[-1].mean((2, 3)))


@contextlib.contextmanager
def frozen_statistics(module):
  """Inside: ``module``'s BatchNorms normalise by the batch's statistics (training mode) and leave their running
  statistics unchanged (the degraded pass: the statistics describe the clean images)."""
  norms = [m for m in module.modules() if isinstance(m, nn.BatchNorm2d)]
  for m in norms:
    m.track_running_stats = False
  try:
    yield
  finally:
    for m in norms:
      m.track_running_stats = True


# ----------------------------------------------------------------------------------------------- the IRD model

def light_params(raw):
  """raw [B, 3] -> theta = softplus(a) [B], centre sigmoid(b) [B, 2] in frame fractions."""
  return F.softplus(raw[:, 0]), torch.sigmoid(raw[:, 1:])


def light_field(theta, center, height, width):
  """``(1 + sqrt(|p - c|^2 + eps))^-theta`` [B, 1, H, W]: pixel (u, v) at (u, v) / W, the centre at
  (cx (W - 1), cy (H - 1)) / W."""
  u = torch.arange(width, dtype=theta.dtype, device=theta.device) / width
  v = torch.arange(height, dtype=theta.dtype, device=theta.device) / width
  cu = center[:, 0] * (width - 1) / width
  cv = center[:, 1] * (height - 1) / width
  d2 = (u[None, None, :] - cu[:, None, None]) ** 2 + (v[None, :, None] - cv[:, None, None]) ** 2
  return torch.pow(1.0 + torch.sqrt(d2 + LIGHT_EPS), -theta[:, None, None])[:, None]


def ird_compose(reflectance, light, depth):
  """``R * L * exp(-BETA * D / mean(D))``, the mean per image."""
  return reflectance * light * torch.exp(-BETA * depth / depth.mean((1, 2, 3), keepdim=True))


def percentile_ratio(x):
  """``p95(g) / (p20(g) + eps)`` per image of the grey image ``g`` (channel mean) of x [B, C, H, W] -> [B]."""
  q = torch.tensor(RATIO_PERCENTILES, dtype=x.dtype, device=x.device) / 100
  p = torch.quantile(x.mean(1).flatten(1), q, dim=1, interpolation="linear")
  return p[0] / (p[1] + RATIO_EPS)


def box_downsample(image, factor):
  """Area mean over ``factor x factor`` blocks (the smoothness term's image at scale s, as JAX makes it)."""
  if factor == 1:
    return image
  b, c, h, w = image.shape
  return image.view(b, c, h // factor, factor, w // factor, factor).mean((3, 5))


def exact_rot_from_axisangle(axisangle):
  """Rodrigues' formula as the JAX step writes it, ``I + sin(t)/t [w]x + (1 - cos t)/t^2 [w]x^2`` with the Taylor
  series below t^2 = 1e-8: [B, 3] -> [B, 4, 4]. Monodepth2's ``w / (t + 1e-7)`` is off by 1e-7 / t, 1e-4 of the
  rotation at the pose net's initial angles (~1e-3)."""
  theta2 = (axisangle ** 2).sum(-1)
  small = theta2 < 1e-8
  safe2 = torch.where(small, torch.ones_like(theta2), theta2)
  theta = torch.sqrt(safe2)
  a = torch.where(small, 1 - theta2 / 6, torch.sin(theta) / theta)[:, None, None]
  b = torch.where(small, 0.5 - theta2 / 24, (1 - torch.cos(theta)) / safe2)[:, None, None]
  x, y, z = axisangle.unbind(-1)
  zero = torch.zeros_like(x)
  w = torch.stack([torch.stack(row, -1) for row in ((zero, -z, y), (z, zero, -x), (-y, x, zero))], -2)
  homogeneous = torch.zeros(len(axisangle), 4, 4, dtype=axisangle.dtype, device=axisangle.device)
  homogeneous[:, :3, :3] = torch.eye(3, dtype=axisangle.dtype, device=axisangle.device) + a * w + b * (w @ w)
  homogeneous[:, 3, 3] = 1
  return homogeneous


# ----------------------------------------------------------------------------------------------- the step

def gaussian_noise(term, scale_index, like):
  """The automask's tie-breaking noise N(0, 1) of ``term`` at the ``scale_index``-th scale, shaped ``like``."""
  del term, scale_index
  return torch.randn_like(like)


class DeLightMono(md2.Monodepth2):
  """The four networks and the DeLightMono terms of one batch (Monodepth2's depth and pose nets and warper)."""

  def __init__(self, height, width, reflectance_channels=64, reflectance_layers=5):
    super().__init__(height, width)
    self.reflectance = ReflectanceNet(reflectance_channels, reflectance_layers)
    self.illumination = IlluminationNet()

  def groups(self):
    """{group: its parameters}, the four groups of docs/losses.md."""
    modules = {"depth": (self.depth_encoder, self.depth_decoder), "pose": (self.pose_encoder, self.pose_decoder),
               "reflectance": (self.reflectance,), "illumination": (self.illumination,)}
    return {group: [p for m in parts for p in m.parameters()] for group, parts in modules.items()}

  def depth(self, images):
    return self.depth_decoder(self.depth_encoder(images))

  def batched_poses(self, images_aug):
    """[T_target_to_source [B, 4, 4] per source], from one pose-net call on the pairs of all sources."""
    b = images_aug.shape[0]
    target = images_aug[:, 0]
    pairs = [torch.cat((images_aug[:, i], target) if frame < 0 else (target, images_aug[:, i]), 1)
             for i, frame in enumerate(md2.FRAME_IDS[1:], start=1)]
    axisangle, translation = self.pose_decoder(self.pose_encoder(torch.cat(pairs, 0)))
    return [md2.transformation_from_parameters(axisangle[i * b:(i + 1) * b, 0], translation[i * b:(i + 1) * b, 0],
                                               invert=frame < 0, rodrigues=exact_rot_from_axisangle)
            for i, frame in enumerate(md2.FRAME_IDS[1:])]

  def forward(self, batch, routed, noise=gaussian_noise):
    """-> {term: scalar}. batch: images, images_aug [B, 3 frames, 3, H, W]; K, inv_K [B, 4, 4] in pixels.

    ``routed``: detach at the crossings, so that the sum's gradient is each group's own; ``noise(term, i, like)``:
    the automask noise of a term's i-th scale.
    """
    images, images_aug, K, inv_K = batch["images"], batch["images_aug"], batch["K"], batch["inv_K"]
    b, num_frames, _, height, width = images.shape
    target_aug = images_aug[:, 0]
    disps = self.depth(target_aug)
    poses = self.batched_poses(images_aug)
    reflectance = self.reflectance(target_aug)
    with torch.no_grad():
      source_reflectances = self.reflectance(images_aug[:, 1:].flatten(0, 1)).view(b, num_frames - 1, 3, height,
                                                                                      width)
    theta, center = light_params(self.illumination(target_aug))
    light = light_field(theta, center, height, width)
    depth = md2.full_resolution_depth(disps[0], (height, width))
    degraded = torch.clamp(ird_compose(target_aug, light, depth), 0, 1).detach()
    with frozen_statistics(self.depth_encoder):
      disps_degraded = self.depth(degraded)

    target, sources = images[:, 0], images[:, 1:]
    refl_target = reflectance.detach() if routed else reflectance
    identity = torch.cat([md2.photometric_error(sources[:, j], target) for j in range(num_frames - 1)], 1)
    identity_refl = torch.cat([md2.photometric_error(source_reflectances[:, j], refl_target)
                               for j in range(num_frames - 1)], 1)
    pe_image = pe_refl = smoothness = 0
    for i, s in enumerate(md2.SCALES):
      depth_s = md2.full_resolution_depth(disps[s], (height, width))
      warped = [self.warp(torch.cat([sources[:, j], source_reflectances[:, j]], 1), depth_s, poses[j], K, inv_K)
                for j in range(num_frames - 1)]
      errors = torch.cat([md2.photometric_error(w[:, :3], target) for w in warped], 1)
      errors_refl = torch.cat([md2.photometric_error(w[:, 3:], refl_target) for w in warped], 1)
      pe_image = pe_image + md2.min_reprojection(errors, identity, noise("pe_image", i, identity))
      pe_refl = pe_refl + md2.min_reprojection(errors_refl, identity_refl, noise("pe_reflectance", i, identity_refl))
      smoothness = smoothness + md2.normalised_smoothness(disps[s], box_downsample(target, 2 ** s)) / 2 ** s
    reconstruction = md2.photometric_error(ird_compose(reflectance, light, depth.detach() if routed else depth),
                                           target).mean()
    degradation = sum((disps[s].detach() - disps_degraded[s]).abs().mean() for s in md2.SCALES)
    scales = len(md2.SCALES)
    return {"pe_image": pe_image / scales, "smoothness": smoothness / scales, "pe_reflectance": pe_refl / scales,
            "degradation": degradation / scales, "reconstruction": reconstruction,
            "ratio": (percentile_ratio(target) - percentile_ratio(light)).abs().mean()}


def group_losses(terms):
  """{group: the sum of its own terms} (docs/losses.md, "One train step, four parameter groups")."""
  shared = terms["pe_image"] + terms["pe_reflectance"]
  return {"depth": shared + terms["degradation"] + md2.SMOOTHNESS_WEIGHT * terms["smoothness"], "pose": shared,
          "reflectance": terms["reconstruction"], "illumination": terms["reconstruction"] + terms["ratio"]}


def total_loss(terms):
  return (terms["pe_image"] + terms["pe_reflectance"] + terms["degradation"] + terms["reconstruction"]
          + terms["ratio"] + md2.SMOOTHNESS_WEIGHT * terms["smoothness"])


def backward(model, batch, variant, noise=gaussian_noise):
  """The forward and the backward of ``variant``; leaves each group's own gradient in its parameters' ``.grad``
  (which must be None) and returns the terms."""
  if variant not in VARIANTS:
    raise ValueError(f"variant {variant!r}: expected one of {VARIANTS}")
  terms = model(batch, routed=variant == "detach", noise=noise)
  if variant == "detach":
    total_loss(terms).backward()
    return terms
  groups = model.groups()
  for group, loss in group_losses(terms).items():
    for p, grad in zip(groups[group], torch.autograd.grad(loss, groups[group], retain_graph=True)):
      p.grad = grad
  return terms


def random_batch(batch_size, height, width, device):
  """torch_monodepth2's batch without the smoothness pyramid (this step box-downsamples the target itself)."""
  batch = md2.random_batch(batch_size, height, width, device)
  del batch["pyramid"]
  return batch


def build(batch_size, height, width, variant, device="cpu", reflectance_channels=64, reflectance_layers=5):
  """-> (step_fn, batch); ``step_fn()`` runs one training step of ``variant`` on ``batch`` and returns the summed
  loss (a float)."""
  if variant not in VARIANTS:
    raise ValueError(f"variant {variant!r}: expected one of {VARIANTS}")
  if height % 32 or width % 32:
    raise ValueError(f"height and width must be multiples of 32 (ResNet stride), got {height}x{width}")
  if batch_size < 1:
    raise ValueError(f"batch_size must be >= 1, got {batch_size}")
  torch.manual_seed(0)
  model = DeLightMono(height, width, reflectance_channels, reflectance_layers).to(device).train()
  optimizers = [torch.optim.Adam(params, lr=1e-4, betas=(0.9, 0.99)) for params in model.groups().values()]
  batch = random_batch(batch_size, height, width, device)

  def step_fn():
    for optimizer in optimizers:
      optimizer.zero_grad()
    terms = backward(model, batch, variant)
    for optimizer in optimizers:
      optimizer.step()
    return total_loss(terms).item()  # also synchronises an accelerator, so wall-clock timing of step_fn is exact

  return step_fn, batch


def main():
  parser = md2.cli_parser(__doc__.split("\n")[0])
  parser.add_argument("--variant", choices=VARIANTS, default="detach", help="gradient routing (module docstring)")
  args = md2.parse_cli(parser)
  step_fn, _ = build(args.batch, args.height, args.width, args.variant, args.device)
  md2.run_cli(args, f"delightmono ({args.variant})", step_fn)


if __name__ == "__main__":
  main()
