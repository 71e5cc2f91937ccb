"""The forward pass of the four networks on one batch: disparities, poses, reflectances, the light field.

Networks see the colour-jittered frames (``images_aug``); the losses compare against the un-jittered ones.
"""
import jax
import jax.numpy as jnp

from delightmono_jax.ops import geometry, illumination


def to_float(images: jax.Array) -> jax.Array:
  """uint8 frames (as shipped to the device) or floats -> float32 in [0, 1]."""
  if images.dtype == jnp.uint8:
    return images.astype(jnp.float32) / 255.0
  return images.astype(jnp.float32)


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


def needs(loss_cfg) -> tuple[bool, int]:
  """Which auxiliary outputs the enabled terms read: (light field?, frames of reflectance: 0, 1 or all=-1)."""
  need_light = loss_cfg.use_reconstruction or loss_cfg.use_ratio or loss_cfg.use_degradation
  reflect = -1 if loss_cfg.use_pe_reflectance else (1 if loss_cfg.use_reconstruction else 0)
  return need_light, reflect


def forward(networks, cfg, variables: dict, batch: dict, train: bool) -> tuple[dict, dict]:
  """Runs the networks the enabled loss terms need. ``variables``: ``{group: {'params', 'batch_stats'?}}``.

  Returns ``(outputs, batch_stats)``: outputs ``disps {s: [B,h,w,1]}``, ``T [S,B,4,4]`` (target -> each source),
  where needed ``reflectance [F',B,H,W,3]`` (frame 0 the target; F' = 1 or F), ``light [B,H,W,1]``,
  ``theta [B]``, ``center [B,2]``.
  """
  offsets = cfg.data.frame_offsets
  frames_aug = to_float(batch["images_aug"])
  b, num_frames, height, width, _ = frames_aug.shape
  stats = {}
  disps, stats["depth"] = _apply(networks.depth, variables["depth"], frames_aug[:, 0], train)
  if cfg.train.pose_source == "ground_truth":
    transforms = geometry.relative_transforms(batch["pose_gt"], cfg.train.ground_truth_pose_scale)
  else:
    (axisangle, translation), stats["pose"] = _apply(networks.pose, variables["pose"],
                                                    pose_pairs(frames_aug, offsets), train)
    num_sources = num_frames - 1
    axisangle = axisangle.reshape(num_sources, b, 3)
    translation = translation.reshape(num_sources, b, 3)
    transforms = jnp.stack([geometry.transformation_from_parameters(axisangle[i], translation[i],
                                                                    invert=offsets[i + 1] < 0)
                            for i in range(num_sources)])
  outputs = {"disps": disps, "T": transforms}
  need_light, reflect = needs(cfg.loss)
  if reflect:
    reflectance, _ = _apply(networks.reflectance, variables["reflectance"], frames_aug[:, 0], train)
    reflectances = [reflectance]
    if reflect < 0:
      # The sources' reflectances are read only by L_pe^R, which never updates the reflectance net: computing them
      # without a backward pass is exact and saves the costliest part of the step (a full-resolution conv net).
      sources = jnp.moveaxis(frames_aug[:, 1:], 1, 0).reshape((num_frames - 1) * b, height, width, 3)
      source_reflectance, _ = _apply(networks.reflectance, variables["reflectance"], sources, train)
      reflectances += list(jax.lax.stop_gradient(source_reflectance).reshape(num_frames - 1, b, height, width, 3))
    outputs["reflectance"] = jnp.stack(reflectances)
  if need_light:
    raw, stats["illumination"] = _apply(networks.illumination, variables["illumination"], frames_aug[:, 0], train)
    theta, center = illumination.light_params(raw, cfg.model.center_range)
    outputs.update(light=illumination.light_field(theta, center, height, width, cfg.model.light_units), theta=theta,
                   center=center)
  return outputs, {k: v for k, v in stats.items() if v is not None}
