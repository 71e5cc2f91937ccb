"""The model: one forward of the four networks, the light field and the degraded pass, for training, validation and
inference alike.

``forward`` runs what a :class:`Needs` asks for, so the train step (``Needs.for_training``: what the enabled loss
terms read), validation (the same, with the networks in inference mode) and inference (``eval.inference``: depth,
reflectance, light field or poses) share one implementation. Adding a network means adding it here, in
``networks.py`` and in the config; the loss terms read its output from the dict this returns.
"""
import dataclasses

import jax
import jax.numpy as jnp

from delightmono_jax.ops import geometry, illumination, metrics
from delightmono_jax.ops.images import to_float

REFLECTANCE_FRAMES = ("none", "target", "all")


@dataclasses.dataclass(frozen=True)
class Degradation:
  """The IRD model's settings for the degraded image ``clip(I_t * L * A(D_t), 0, 1)`` of ``L_dg``."""
  beta: float
  attenuation_sign: float
  mean_normalised: bool
  # "separate": the degraded frames in a pass of their own (in training each pass normalised by its own batch's
  # statistics); "joint": the clean and degraded targets in one pass, normalised together, whose clean half is then
  # L_dg's target (``disps_dg_clean``)
  statistics: str = "separate"

  @classmethod
  def from_loss(cls, loss_cfg) -> "Degradation":
    return cls(loss_cfg.beta, loss_cfg.attenuation_sign, loss_cfg.attenuation_depth == "mean_normalised",
               loss_cfg.degradation_statistics)


@dataclasses.dataclass(frozen=True)
class Needs:
  """What ``forward`` computes.

  ``pose_offsets``: the frames' temporal offsets (frame 0 the target) for the pose net; empty: no pose net.
  ``reflectance``: of no frame, of the target only, or of every frame (the sources' without a gradient).
  ``degradation``: with settings, the depth net's disparities on the degraded target (needs ``depth``, ``light``).
  """
  depth: bool = True
  pose_offsets: tuple = ()
  reflectance: str = "none"
  light: bool = False
  degradation: Degradation | None = None

  def __post_init__(self):
    if self.reflectance not in REFLECTANCE_FRAMES:
      raise ValueError(f"Needs.reflectance={self.reflectance!r}: expected one of {REFLECTANCE_FRAMES}")
    if self.degradation is not None and not (self.depth and self.light):
      raise ValueError("Needs.degradation needs depth and light: the degraded image is built from both")

  @classmethod
  def for_training(cls, cfg) -> "Needs":
    """The outputs the enabled loss terms read (``train.loss_terms.compute_terms``)."""
    loss = cfg.loss
    reflectance = "all" if loss.use_pe_reflectance else ("target" if loss.use_reconstruction else "none")
    degradation = Degradation.from_loss(loss) if loss.use_degradation else None
    pose_offsets = () if cfg.train.pose_source == "ground_truth" else tuple(cfg.data.frame_offsets)
    light = loss.use_reconstruction or loss.use_ratio or loss.use_degradation
    return cls(depth=True, pose_offsets=pose_offsets, reflectance=reflectance, light=light, degradation=degradation)


def _apply(network, variables, x, train):
  """Applies a Linen module; returns (output, updated batch_stats or the unchanged ones)."""
  if "batch_stats" in variables and train:
    out, updates = network.apply(variables, x, train=True, mutable=["batch_stats"])
    return out, updates["batch_stats"]
  return network.apply(variables, x, train=train), variables.get("batch_stats")


def pose_pairs(frames: jax.Array, offsets) -> jax.Array:
  """Pairs ``[S*B, H, W, 6]`` in temporal order for each source offset: ``[I_o, I_0]`` if ``o < 0`` else
  ``[I_0, I_o]`` (``frames [B, F, H, W, 3]``, frame 0 the target)."""
  pairs = []
  for i, offset in enumerate(offsets[1:], start=1):
    first, second = (frames[:, i], frames[:, 0]) if offset < 0 else (frames[:, 0], frames[:, i])
    pairs.append(jnp.concatenate([first, second], axis=-1))
  return jnp.concatenate(pairs, axis=0)


def _poses(networks, variables, frames, offsets, train):
  """Target -> each source transforms ``[S, B, 4, 4]`` from the pose net, and its statistics."""
  b, num_frames = frames.shape[:2]
  (axisangle, translation), stats = _apply(networks.pose, variables["pose"], pose_pairs(frames, offsets), train)
  num_sources = num_frames - 1
  axisangle = axisangle.reshape(num_sources, b, 3)
  translation = translation.reshape(num_sources, b, 3)
  transforms = jnp.stack([geometry.transformation_from_parameters(axisangle[i], translation[i],
                                                                  invert=offsets[i + 1] < 0)
                          for i in range(num_sources)])
  return transforms, stats


def _reflectances(networks, variables, frames, which, train):
  """``[F', B, H, W, 3]``: the target's reflectance, then (``which == "all"``) the sources' without a gradient."""
  b, num_frames, height, width, _ = frames.shape
  reflectance, _ = _apply(networks.reflectance, variables["reflectance"], frames[:, 0], train)
  reflectances = [reflectance]
  if which == "all":
    # The sources' reflectances are read only by L_pe^R, which never updates the reflectance net: computing them
    # without a backward pass is exact and saves the costliest part of the step (a full-resolution conv net).
    sources = jnp.moveaxis(frames[:, 1:], 1, 0).reshape((num_frames - 1) * b, height, width, 3)
    source_reflectance, _ = _apply(networks.reflectance, variables["reflectance"], sources, train)
    reflectances += list(jax.lax.stop_gradient(source_reflectance).reshape(num_frames - 1, b, height, width, 3))
  return jnp.stack(reflectances)


def forward(networks, model_cfg, variables: dict, frames: jax.Array, train: bool, needs: Needs, *,
            transforms=None, fov=None) -> tuple[dict, dict]:
  """Runs the networks ``needs`` asks for on ``frames``.

  Args:
    model_cfg: ``config.ModelConfig`` (depth range, scales, the light field's centre range and units); None
      when ``needs`` asks for poses only (the pose net reads no model setting).
    variables: ``{group: {'params', 'batch_stats'?}}``.
    frames: the networks' inputs ``[B, F, H, W, 3]`` uint8 or float in [0, 1], frame 0 the target (in training the
      colour-jittered frames; the losses compare against the un-jittered ones).
    train: batch statistics from the batch (and returned updated) or the running ones.
    transforms: ``[S, B, 4, 4]`` target -> source transforms returned as ``T`` without the pose net (ground-truth
      poses).
    fov: the field of view ``[B, H, W, 1]`` (1 inside; default all ones), where the degraded image is built.

  Returns ``(outputs, batch_stats)``: outputs, where needed, ``disps {s: [B, H / 2^s, W / 2^s, 1]}`` (sigmoid; the
  finest scale's depth at full resolution is the IRD model's D), ``T [S, B, 4, 4]`` (target -> each source),
  ``reflectance [F', B, H, W, 3]``, ``light [B, H, W, 1]``, ``theta [B]``, ``center [B, 2]``, ``degraded
  [B, H, W, 3]`` (the degraded target, no gradient), ``disps_degraded {s: ...}`` (its disparities; its pass
  updates no statistics: they describe the clean images) and, with joint statistics, ``disps_dg_clean {s: ...}``
  (the clean target's disparities from the pass it shares with the degraded one).
  """
  frames = to_float(frames)
  _, _, height, width, _ = frames.shape
  outputs, stats = {}, {}
  if needs.depth:
    disps, stats["depth"] = _apply(networks.depth, variables["depth"], frames[:, 0], train)
    outputs["disps"] = disps
  if needs.pose_offsets:
    outputs["T"], stats["pose"] = _poses(networks, variables, frames, needs.pose_offsets, train)
  elif transforms is not None:
    outputs["T"] = transforms
  if needs.reflectance != "none":
    outputs["reflectance"] = _reflectances(networks, variables, frames, needs.reflectance, train)
  if needs.light:
    raw, stats["illumination"] = _apply(networks.illumination, variables["illumination"], frames[:, 0], train)
    theta, center = illumination.light_params(raw, model_cfg.center_range)
    outputs.update(light=illumination.light_field(theta, center, height, width, model_cfg.light_units), theta=theta,
                   center=center)
  if needs.degradation is not None:
    fov = jnp.ones_like(frames[:, 0, ..., :1]) if fov is None else fov
    settings = needs.degradation
    depth = metrics.full_resolution_depth(outputs["disps"][model_cfg.scales[0]], model_cfg.min_depth,
                                          model_cfg.max_depth, height, width)
    degraded = jax.lax.stop_gradient(illumination.degrade(
        frames[:, 0], outputs["light"], depth, settings.beta,
        settings.attenuation_sign, fov, settings.mean_normalised))
    outputs["degraded"] = degraded
    if settings.statistics == "joint":
      joint = _apply(networks.depth, variables["depth"], jnp.concatenate([frames[:, 0], degraded]), train)[0]
      outputs["disps_dg_clean"] = {s: d[:degraded.shape[0]] for s, d in joint.items()}
      outputs["disps_degraded"] = {s: d[degraded.shape[0]:] for s, d in joint.items()}
    else:
      outputs["disps_degraded"] = _apply(networks.depth, variables["depth"], degraded, train)[0]
  return outputs, {k: v for k, v in stats.items() if v is not None}
