"""Camera geometry: Rodrigues rotations, rigid transforms, back-projection, projection and the inverse warp.

Conventions (docs/conventions.md): pixel (u, v) = (column, row) with centres at integers; ``K [B, 3, 3]`` in pixels;
``T [B, 4, 4]`` maps points of the target camera into the source camera.
"""
import jax
import jax.numpy as jnp

from delightmono_jax.ops.checks import check_float, check_same_hw, check_shape
from delightmono_jax.ops.sampling import bilinear_sample

_SMALL_ANGLE2 = 1e-8  # below this squared angle the Taylor series is exact to float32 precision
_MIN_Z = 1e-7
_INSIDE_TOL = 1e-3  # pixels: round-off at the border must not flag an exact correspondence as outside


def _skew(w: jax.Array) -> jax.Array:
  x, y, z = w[..., 0], w[..., 1], w[..., 2]
  zero = jnp.zeros_like(x)
  return jnp.stack([jnp.stack([zero, -z, y], -1),
                    jnp.stack([z, zero, -x], -1),
                    jnp.stack([-y, x, zero], -1)], -2)


def rot_from_axisangle(axisangle: jax.Array) -> jax.Array:
  """Rodrigues' formula ``R = I + A [w]x + B [w]x^2``; ``axisangle [..., 3]`` -> ``[..., 3, 3]``.

  ``A = sin(t)/t`` and ``B = (1 - cos t)/t^2`` switch to their Taylor series near ``t = 0`` (double ``where``), so
  value and gradient are finite and exact at zero rotation.
  """
  check_shape("axisangle", axisangle, "[..., 3]", last=3)
  theta2 = jnp.sum(axisangle**2, axis=-1)
  small = theta2 < _SMALL_ANGLE2
  safe2 = jnp.where(small, 1.0, theta2)
  theta = jnp.sqrt(safe2)
  a = jnp.where(small, 1.0 - theta2 / 6.0, jnp.sin(theta) / theta)
  b = jnp.where(small, 0.5 - theta2 / 24.0, (1.0 - jnp.cos(theta)) / safe2)
  w = _skew(axisangle)
  eye = jnp.eye(3, dtype=axisangle.dtype)
  return eye + a[..., None, None] * w + b[..., None, None] * (w @ w)


def transformation_from_parameters(axisangle: jax.Array, translation: jax.Array, invert: bool = False) -> jax.Array:
  """``[R | t]`` as a 4x4 matrix from ``axisangle [..., 3]`` and ``translation [..., 3]``; ``invert`` gives its exact
  inverse ``[R^T | -R^T t]`` (Monodepth2's convention for the pair whose source is the earlier frame)."""
  check_shape("translation", translation, "[..., 3]", last=3)
  rot = rot_from_axisangle(axisangle)
  t = translation[..., :, None]
  if invert:
    rot = jnp.swapaxes(rot, -1, -2)
    t = -rot @ t
  top = jnp.concatenate([rot, t], axis=-1)
  bottom = jnp.broadcast_to(jnp.array([0.0, 0.0, 0.0, 1.0], rot.dtype), top.shape[:-2] + (1, 4))
  return jnp.concatenate([top, bottom], axis=-2)


def relative_transforms(poses: jax.Array, translation_scale: float = 1.0) -> jax.Array:
  """Camera-to-world ``poses [B, F, 4, 4]`` (frame 0 the target) -> ``T_t_to_s = inv(pose_s) @ pose_t``
  ``[F-1, B, 4, 4]`` for each source, translations multiplied by ``translation_scale``."""
  check_shape("poses", poses, "[B, F, 4, 4]", rank=4)
  relative = jnp.linalg.inv(poses[:, 1:]) @ poses[:, :1]
  relative = relative.at[..., :3, 3].multiply(translation_scale)
  return jnp.moveaxis(relative, 1, 0)


def pixel_grid(height: int, width: int, dtype=jnp.float32) -> jax.Array:
  """Homogeneous pixel centres ``[H, W, 3]`` = (u, v, 1)."""
  v, u = jnp.meshgrid(jnp.arange(height, dtype=dtype), jnp.arange(width, dtype=dtype), indexing="ij")
  return jnp.stack([u, v, jnp.ones_like(u)], axis=-1)


def backproject(depth: jax.Array, inv_K: jax.Array) -> jax.Array:
  """Camera-frame points ``D(p) K^-1 p``: ``depth [B, H, W, 1]``, ``inv_K [B, 3, 3]`` -> ``[B, H, W, 3]``."""
  check_shape("depth", depth, "[B, H, W, 1]", rank=4, last=1)
  check_shape("inv_K", inv_K, "[B, 3, 3]", rank=3)
  if inv_K.shape[1:] != (3, 3):
    raise ValueError(f"inv_K: got shape {tuple(inv_K.shape)}, expected [B, 3, 3]")
  _, height, width, _ = depth.shape
  rays = jnp.einsum("bij,hwj->bhwi", inv_K, pixel_grid(height, width, depth.dtype))
  return depth * rays


def project(points: jax.Array, K: jax.Array, T: jax.Array) -> tuple[jax.Array, jax.Array]:
  """Projects target-frame ``points [B, H, W, 3]`` into the camera ``K T``.

  Returns ``uv [B, H, W, 2]`` in pixels and the depth ``z [B, H, W, 1]`` in the source camera (``z`` is clamped
  away from zero only for the division; the returned ``z`` is the true one, for validity tests).
  """
  check_shape("points", points, "[B, H, W, 3]", rank=4, last=3)
  _check_K(K)
  check_shape("T", T, "[B, 4, 4]", rank=3)
  if T.shape[1:] != (4, 4):
    raise ValueError(f"T: got shape {tuple(T.shape)}, expected [B, 4, 4]")
  cam = jnp.einsum("bij,bhwj->bhwi", T[:, :3, :3], points) + T[:, None, None, :3, 3]
  pix = jnp.einsum("bij,bhwj->bhwi", K, cam)
  z = pix[..., 2:3]
  safe_z = jnp.where(jnp.abs(z) < _MIN_Z, _MIN_Z, z)
  return pix[..., :2] / safe_z, cam[..., 2:3]


def _check_K(K):
  if getattr(K, "ndim", 0) != 3 or K.shape[1:] != (3, 3):
    raise ValueError(f"K: got shape {tuple(getattr(K, 'shape', ()))}, expected [B, 3, 3] (pixels)")


def inverse_warp(source: jax.Array, depth: jax.Array, T: jax.Array, K: jax.Array) -> tuple[jax.Array, jax.Array]:
  """Synthesises the target view from ``source [B, H, W, C]`` with the target ``depth [B, H, W, 1]``.

  ``T [B, 4, 4]`` maps target to source, ``K [B, 3, 3]`` in pixels at this resolution. Returns the warped image
  ``[B, H, W, C]`` and ``valid [B, H, W, 1]`` (1.0 where the point lies in front of the source camera and projects
  inside the source image).
  """
  check_shape("source", source, "[B, H, W, C]", rank=4)
  check_float("source", source)
  check_shape("depth", depth, "[B, H, W, 1]", rank=4, last=1)
  check_same_hw("source", source, "depth", depth)
  _check_K(K)
  points = backproject(depth, jnp.linalg.inv(K))
  uv, z = project(points, K, T)
  _, height, width, _ = source.shape
  u, v = uv[..., 0], uv[..., 1]
  lo, hi_u, hi_v = -_INSIDE_TOL, width - 1 + _INSIDE_TOL, height - 1 + _INSIDE_TOL
  inside = (u >= lo) & (u <= hi_u) & (v >= lo) & (v <= hi_v)
  valid = (inside[..., None] & (z > _MIN_Z)).astype(source.dtype)
  return bilinear_sample(source, uv), valid
