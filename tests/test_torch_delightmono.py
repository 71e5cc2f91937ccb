"""The PyTorch DeLightMono step of ``benchmarks/torch_delightmono.py`` computes the JAX step's: from the same weights,
batch and automask noise, both of its gradient routings give every parameter group the gradient that ``jax.grad``
of ``train.step.loss_and_aux`` gives it, with the same term values and BatchNorm statistics, so that the benchmark
compares the two frameworks on one computation.

Tolerances. The two torch routings run the same forward, so they take the same branch at every ReLU, minimum and
floor, and agree to round-off (bitwise, as measured). Against JAX, float32 round-off differs (convolution and box
filter summation orders, BatchNorm, ``grid_sample``'s normalised coordinates), by ~1e-6 in the term values (<= 5e-5
checked: SSIM's cancellation amplifies it in the small ones). In the gradients it also flips the branch of a
piecewise operation wherever an input lies within round-off of its kink, and each flip moves the gradient by a
whole element's or pixel's contribution; ``condition`` makes such inputs rare, and what remains, measured over 12
seeds, is <= 7e-5 for the depth, reflectance and illumination groups (checked: 5e-4) and <= 1.5e-3 for the pose
group (checked: 1e-2), whose gradient is a small residual of per-pixel contributions that nearly cancel at
initialisation. The unrouted sum (a detach missing) is off by >= 5e-3 in the depth group and >= 3e-2 in the
reflectance group against JAX, and by as much against the other routing, where the tolerance is 1e-6.
"""
import numpy as np
import pytest

torch = pytest.importorskip("torch")

import jax  # noqa: E402
import torch.nn.functional as F  # noqa: E402
import jax.numpy as jnp  # noqa: E402

from benchmarks import torch_delightmono as tdm, torch_monodepth2 as md2  # noqa: E402
from delightmono_jax import config, models  # noqa: E402
from flax import traverse_util  # noqa: E402
from delightmono_jax.train.state import split_variables  # noqa: E402
from delightmono_jax.train.step import loss_and_aux  # noqa: E402
from delightmono_jax.weights import convert  # noqa: E402
from delightmono_jax.weights.monodepth2 import depth_net_to_monodepth2, pose_net_to_monodepth2  # noqa: E402
from delightmono_jax.weights.torchvision import resnet_to_torchvision  # noqa: E402

B, H, W = 2, 64, 64
TERM_RTOL = 5e-5
JAX_GRAD_RTOL = {"depth": 5e-4, "pose": 1e-2, "reflectance": 5e-4, "illumination": 5e-4}
VARIANT_RTOL = 1e-6
REFLECTANCE_CHANNELS = 8
SUBMODULES = {"depth": ("depth_encoder", "depth_decoder"), "pose": ("pose_encoder", "pose_decoder"),
              "reflectance": ("reflectance",), "illumination": ("illumination",)}
POSE_NAMES = {"net.0": "squeeze", "net.1": "pose_0", "net.2": "pose_1", "net.3": "pose_2"}


def _depth_decoder_name(key):
  """Monodepth2's ``decoder.{k}`` (k: (upconv, i, j) for i = 4..0, j = 0, 1, then the dispconvs) -> the names of
  torch_monodepth2.DepthDecoder."""
  _, k, rest = key.split(".", 2)
  k = int(k)
  if k < 10:
    return f"upconv{k % 2}.{4 - k // 2}.{rest.removeprefix('conv.')}"
  return f"dispconv.{k - 10}.{rest}"


def _encoder(state_dict):
  """Monodepth2's ``encoder.pth`` -> torchvision names without the classifier and the metadata."""
  return {k.removeprefix("encoder."): v for k, v in state_dict.items()
          if k.startswith("encoder.") and not k.startswith("encoder.fc.")}


def torch_state_dicts(params, stats):
  """JAX params (or gradients, shaped alike) and statistics -> {DeLightMono submodule: its state dict}, through
  the package's converters."""
  def variables(group):
    return {"params": params[group], **({"batch_stats": stats[group]} if group in stats else {})}

  depth = depth_net_to_monodepth2(variables("depth"), H, W)
  pose = pose_net_to_monodepth2(variables("pose"))
  illumination = variables("illumination")
  return {
      "depth_encoder": _encoder(depth["encoder"]),
      "depth_decoder": {_depth_decoder_name(k): v for k, v in depth["depth"].items()},
      "pose_encoder": _encoder(pose["pose_encoder"]),
      "pose_decoder": {f"{POSE_NAMES[k[:5]]}{k[5:]}": v for k, v in pose["pose"].items()},
      "reflectance": convert.to_torch(variables("reflectance"), lambda path: path[0].replace("_", ".")),
      "illumination": {
          **{f"encoder.{k}": v for k, v in resnet_to_torchvision(
              {"params": illumination["params"]["encoder"],
               "batch_stats": illumination["batch_stats"]["encoder"]}).items()},
          **convert.to_torch({"params": {"head": illumination["params"]["head"]}}, lambda path: "head")},
  }


def _batch():
  """Neighbouring frames as shifted crops of one smooth dark texture (so that warps have something to explain, and
  see ``condition`` for why dark); the networks' input brighter than the losses' (a colour jitter)."""
  rng = np.random.default_rng(0)
  coarse = torch.from_numpy(rng.uniform(0.03, 0.27, (B, 3, (H + 8) // 8, (W + 8) // 8)))
  texture = F.interpolate(coarse, size=(H + 8, W + 8), mode="bicubic", align_corners=False).numpy()
  texture = np.clip(texture, 0, 1).transpose(0, 2, 3, 1)[:, None]
  images = np.concatenate([texture[:, :, 4:4 + H, 4:4 + W], texture[:, :, 3:3 + H, 5:5 + W],
                           texture[:, :, 6:6 + H, 3:3 + W]], axis=1).astype(np.float32)
  K = np.array([[0.82 * W, 0, 0.5 * W], [0, 1.02 * H, 0.5 * H], [0, 0, 1]], np.float32)
  return {"images": images, "images_aug": 1.1 * images, "K": np.tile(K, (B, 1, 1))}


def condition(params):
  """The random initial weights, conditioned so that float32 round-off decides no branch of a piecewise operation
  (ReLU, the automask's minimum, bilinear sampling's floor) differently in the two frameworks: each such branch
  moves a group's gradient by a whole element's or pixel's contribution, up to 1e-2 at these sizes. BatchNorm
  biases + 2 leave ~2 % of the ResNets' ReLU inputs near 0 rather than half of them (one element of a 2x2 layer4
  map holds an eighth of its channel); the pose head x 10 makes the warps move pixels by a few pixels rather than
  1e-3 (where nearly every sample sits within round-off of an integer); the illumination head x 0.1 keeps the
  light field's parameters in range with the larger features; the reflectance net's weights x 3 give R contrast
  (its initial output is flat, std 1e-4, so L_pe^R would be round-off alone), its output bias - 2 makes R dark.
  Dark, because SSIM's variance ``E[x^2] - mu^2`` cancels in float32 with an error of ~ulp(mu^2) / C2 (3e-5 at
  mu = 0.5: JAX's own jit and eager SSIMs differ by that much), the size of the automask's 1e-5 tie-breaking
  noise, so that the two frameworks order nearly tied candidates differently; at mu ~0.15 it is ten times smaller.
  """
  flat = traverse_util.flatten_dict(params)
  for key, value in flat.items():
    if key[-1] == "bias" and key[:-1] + ("scale",) in flat:
      flat[key] = value + 2.0
    elif key[0] == "reflectance":
      flat[key] = 3.0 * value - (2.0 if key[1:] == ("recon", "conv", "bias") else 0.0)
    elif key[:3] == ("pose", "decoder", "pose_2"):
      flat[key] = 10.0 * value
    elif key[:2] == ("illumination", "head"):
      flat[key] = 0.1 * value
  return traverse_util.unflatten_dict(flat)


def _torch_batch(batch):
  K = np.tile(np.eye(4, dtype=np.float32), (B, 1, 1))
  K[:, :3, :3] = batch["K"]
  K = torch.from_numpy(K)
  return {"images": torch.from_numpy(batch["images"].transpose(0, 1, 4, 2, 3).copy()),
          "images_aug": torch.from_numpy(batch["images_aug"].transpose(0, 1, 4, 2, 3).copy()),
          "K": K, "inv_K": torch.linalg.inv(K)}


def _jax_noise(rng, scales):
  """The automask noise compute_terms draws: split(rng, 2 * scales), L_pe^I's from the even keys, L_pe^R's from the
  odd ones, N(0, 1) of the identity errors' shape [B, H, W, sources] -> torch's [B, sources, H, W]."""
  keys = jax.random.split(rng, 2 * scales)
  noise = {(term, i): torch.from_numpy(np.asarray(jax.random.normal(keys[2 * i + k], (B, H, W, 2), jnp.float32))
                                       .transpose(0, 3, 1, 2).copy())
           for i in range(scales) for k, term in enumerate(("pe_image", "pe_reflectance"))}
  return lambda term, i, like: noise[term, i]


def make_reference(seed=0):
  """The JAX step's routed gradient, terms and new statistics, and a torch model holding the same weights."""
  torch.set_num_threads(1)
  cfg = config.load_config("delightmono_r18", [f"data.height={H}", f"data.width={W}", f"train.batch_size={B}",
                                               f"model.reflectance_channels={REFLECTANCE_CHANNELS}"])
  # the choices the torch step implements (its module docstring)
  assert (cfg.model.max_depth, cfg.model.center_range, cfg.model.light_units) == (md2.MAX_DEPTH, 1.0, "width")
  assert (cfg.loss.attenuation_sign, cfg.loss.beta, cfg.loss.attenuation_depth, cfg.loss.reconstruction_scales,
          cfg.loss.degradation_form, cfg.loss.degradation_scales, cfg.loss.ratio_image, cfg.loss.mask_saturated) == (
              -1.0, tdm.BETA, "mean_normalised", "finest", "one_sided", "all", "mean", False)
  assert (cfg.loss.ratio_hi, cfg.loss.ratio_lo, cfg.loss.ratio_eps) == (*tdm.RATIO_PERCENTILES, tdm.RATIO_EPS)
  assert [getattr(cfg.loss, f"w_{t}") for t in ("pe_image", "pe_reflectance", "degradation", "reconstruction",
                                                 "ratio", "smoothness")] == [1.0] * 5 + [md2.SMOOTHNESS_WEIGHT]
  assert (cfg.model.scales, cfg.model.min_depth, cfg.model.pose_scale, cfg.loss.ssim_weight, cfg.loss.automask) == (
      md2.SCALES, md2.MIN_DEPTH, md2.POSE_SCALE, md2.SSIM_WEIGHT, True)
  networks = models.build_networks(cfg.model)
  params, stats = split_variables(models.init_variables(networks, jax.random.PRNGKey(seed), H, W))
  params = condition(params)
  batch, rng = _batch(), jax.random.PRNGKey(seed + 7)
  grad_fn = jax.jit(jax.grad(lambda p, s, b, r: loss_and_aux(p, s, b, r, networks, cfg), has_aux=True))
  grads, (terms, new_stats) = grad_fn(params, stats, batch, rng)
  model = tdm.DeLightMono(H, W, REFLECTANCE_CHANNELS, cfg.model.reflectance_layers)
  for name, state_dict in torch_state_dicts(params, stats).items():
    model.get_submodule(name).load_state_dict({k: torch.from_numpy(np.array(v)) for k, v in state_dict.items()})
  return {"state": model.state_dict(), "batch": _torch_batch(batch), "noise": _jax_noise(rng, len(cfg.model.scales)),
          "grads": torch_state_dicts(grads, stats), "terms": {k: float(v) for k, v in terms.items()},
          "stats": torch_state_dicts(params, new_stats)}


@pytest.fixture(scope="module")
def reference():
  return make_reference()


def run(reference, variant=None):
  """One forward and backward of ``variant`` (None: one backward of the unrouted sum, the detach variant with its
  detaches missing) from the reference weights -> (the model after it, its terms, its gradients by submodule)."""
  model = tdm.DeLightMono(H, W, REFLECTANCE_CHANNELS)
  model.load_state_dict(reference["state"])
  if variant is None:
    terms = model(reference["batch"], routed=False, noise=reference["noise"])
    tdm.total_loss(terms).backward()
  else:
    terms = tdm.backward(model, reference["batch"], variant, reference["noise"])
  grads = {name: {k: p.grad.numpy() for k, p in model.get_submodule(name).named_parameters()}
           for names in SUBMODULES.values() for name in names}
  return model, {k: float(v.detach()) for k, v in terms.items()}, grads


def group_errors(grads, expected):
  """{group: |grads - expected| / |expected| over all the group's parameters}."""
  errors = {}
  for group, names in SUBMODULES.items():
    diff = sum(float(np.sum((grads[n][k].astype(np.float64) - expected[n][k]) ** 2)) for n in names for k in grads[n])
    norm = sum(float(np.sum(np.asarray(expected[n][k], np.float64) ** 2)) for n in names for k in grads[n])
    assert norm > 0, group
    errors[group] = (diff / norm) ** 0.5
  return errors


@pytest.fixture(scope="module")
def runs(reference):
  return {variant: run(reference, variant) for variant in tdm.VARIANTS}


@pytest.mark.parametrize("variant", tdm.VARIANTS)
def test_each_group_gets_the_jax_steps_gradient_and_terms(reference, runs, variant):
  model, terms, grads = runs[variant]
  assert terms.keys() == reference["terms"].keys()
  for name, value in terms.items():
    assert value == pytest.approx(reference["terms"][name], rel=TERM_RTOL), name
  errors = group_errors(grads, reference["grads"])
  assert all(errors[g] <= JAX_GRAD_RTOL[g] for g in errors), errors
  # the BatchNorm statistics: the pose net's over both pairs at once, the degraded pass leaving the depth net's
  for name, state_dict in reference["stats"].items():
    for key, value in state_dict.items():
      if key.endswith(("running_mean", "running_var")):
        np.testing.assert_allclose(model.get_submodule(name).get_buffer(key).numpy(), value, rtol=1e-4,
                                   atol=1e-6, err_msg=f"{name}.{key}")


def test_both_routings_give_the_same_gradients(runs):
  """Same forward (a detach changes no value), so the same branches everywhere: round-off alone separates them."""
  errors = group_errors(runs["detach"][2], runs["per-group"][2])
  assert max(errors.values()) <= VARIANT_RTOL, errors


def test_the_checks_fail_without_the_routing(reference, runs):
  """The unrouted sum gives the reflectance net L_pe^R's gradient and the depth net L_rec's: both checks above
  would fail."""
  _, _, grads = run(reference)
  against_jax, against_torch = group_errors(grads, reference["grads"]), group_errors(grads, runs["per-group"][2])
  for group in ("depth", "reflectance"):
    assert against_jax[group] > 10 * JAX_GRAD_RTOL[group], against_jax
    assert against_torch[group] > 1000 * VARIANT_RTOL, against_torch
