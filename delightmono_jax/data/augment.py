"""Monodepth2-style augmentation, one random draw per sample shared by all its frames.

Horizontal flip (p = 0.5, K mirrored by the caller with ``intrinsics.flip_intrinsics``) and colour jitter
(p = 0.5; brightness, contrast, saturation factors in [0.8, 1.2], hue shift in [-0.1, 0.1], applied in a random
order as torchvision's ``ColorJitter``). The networks see the jittered frames; the losses the un-jittered ones.
Vectorised numpy over ``[F, H, W, 3]`` float32 frames in [0, 1] (the hue rotation per frame in OpenCV,
ten times faster than numpy's HSV).
"""
import dataclasses

import cv2
import numpy as np

_GRAY = np.array([0.299, 0.587, 0.114], dtype=np.float32)   # torchvision rgb_to_grayscale weights


@dataclasses.dataclass(frozen=True)
class Jitter:
  """One colour-jitter draw: ``order`` is a permutation of (brightness, contrast, saturation, hue)."""
  order: tuple[int, ...]
  brightness: float
  contrast: float
  saturation: float
  hue: float


@dataclasses.dataclass(frozen=True)
class Augmentation:
  flip: bool
  jitter: Jitter | None


def draw(rng: np.random.Generator, flip_prob: float = 0.5, jitter_prob: float = 0.5,
         brightness=(0.8, 1.2), contrast=(0.8, 1.2), saturation=(0.8, 1.2), hue=(-0.1, 0.1)) -> Augmentation:
  """Draws one sample's augmentation (always the same number of draws, so streams stay aligned)."""
  flip = rng.random() < flip_prob
  do_jitter = rng.random() < jitter_prob
  order = tuple(int(i) for i in rng.permutation(4))
  b, c, s, h = (rng.uniform(*r) for r in (brightness, contrast, saturation, hue))
  return Augmentation(bool(flip), Jitter(order, b, c, s, h) if do_jitter else None)


def grayscale(images: np.ndarray) -> np.ndarray:
  """``[..., 3]`` -> ``[..., 1]``."""
  return (images @ _GRAY)[..., None]


def adjust_brightness(images, factor):
  return np.clip(images * factor, 0.0, 1.0)


def adjust_contrast(images, factor):
  """Blend with the mean gray level of each frame (``images [F, H, W, 3]``)."""
  mean = grayscale(images).mean(axis=(-3, -2, -1), keepdims=True)
  return np.clip(factor * images + (1.0 - factor) * mean, 0.0, 1.0)


def adjust_saturation(images, factor):
  return np.clip(factor * images + (1.0 - factor) * grayscale(images), 0.0, 1.0)


def adjust_hue(images, shift):
  """Rotates the hue of ``[..., H, W, 3]`` frames by ``shift`` turns (OpenCV's float HSV, hue in degrees)."""
  frames = np.ascontiguousarray(images, dtype=np.float32).reshape((-1,) + images.shape[-3:])
  out = np.empty_like(frames)
  for i, frame in enumerate(frames):
    hsv = cv2.cvtColor(frame, cv2.COLOR_RGB2HSV)
    hsv[..., 0] = (hsv[..., 0] + 360.0 * shift) % 360.0
    out[i] = cv2.cvtColor(hsv, cv2.COLOR_HSV2RGB)
  return np.clip(out, 0.0, 1.0).reshape(images.shape)


def color_jitter(images: np.ndarray, jitter: Jitter) -> np.ndarray:
  """Applies one draw to every frame of ``images [F, H, W, 3]`` float in [0, 1]."""
  ops = (lambda x: adjust_brightness(x, jitter.brightness), lambda x: adjust_contrast(x, jitter.contrast),
         lambda x: adjust_saturation(x, jitter.saturation), lambda x: adjust_hue(x, jitter.hue))
  out = images
  for i in jitter.order:
    out = ops[i](out)
  return out.astype(np.float32)


def flip_horizontal(array: np.ndarray, width_axis: int) -> np.ndarray:
  return np.ascontiguousarray(np.flip(array, axis=width_axis))
