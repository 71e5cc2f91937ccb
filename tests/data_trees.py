"""Tiny on-disk datasets for the data tests. Every frame is a constant colour that encodes it:
red = frame code, green = sequence number, blue = 7, so an item's frames can be checked by content."""
import json
import os

import cv2
import numpy as np

from delightmono_jax.data import splits


def frame_code(n: int) -> int:
  return (20 + 9 * n) % 256


def frame_image(sequence_number: int, n: int, height: int, width: int) -> np.ndarray:
  """uint8 RGB [H, W, 3]."""
  image = np.empty((height, width, 3), np.uint8)
  image[..., 0], image[..., 1], image[..., 2] = frame_code(n), sequence_number, 7
  return image


def write_rgb(path, image):
  os.makedirs(os.path.dirname(path), exist_ok=True)
  cv2.imwrite(path, cv2.cvtColor(image, cv2.COLOR_RGB2BGR))


def decode(images) -> list[tuple[int, int]]:
  """[F, H, W, 3] float in [0, 1] or uint8 -> [(red, green)] of the first pixel of each frame."""
  images = np.asarray(images)
  if images.dtype != np.uint8:
    images = np.round(images * 255).astype(np.uint8)
  return [(int(f[0, 0, 0]), int(f[0, 0, 1])) for f in images]


def make_synthetic(root, sequences=2, frames=6, height=32, width=40):
  """The synthetic layout (docs/data_and_evaluation.md) with splits train (seq 0), val (seq 1), test (seq 1)."""
  rng = np.random.default_rng(0)
  for s in range(sequences):
    seq = f"seq_{s:03d}"
    d = os.path.join(root, seq)
    for n in range(frames):
      name = splits.synthetic_frame_name(n)
      write_rgb(os.path.join(d, "rgb", name + ".png"), frame_image(s, n, height, width))
      os.makedirs(os.path.join(d, "depth"), exist_ok=True)
      depth = np.full((height, width), 50.0 + n, np.float32)
      np.save(os.path.join(d, "depth", name + ".npy"), depth)
      os.makedirs(os.path.join(d, "maps"), exist_ok=True)
      albedo = rng.random((height, width, 3)).astype(np.float16)
      np.savez(os.path.join(d, "maps", name + ".npz"), valid=np.ones((height, width), bool), albedo=albedo,
               illumination=np.full((height, width), 0.5, np.float16))
    poses = np.tile(np.eye(4), (frames, 1, 1))
    poses[:, 0, 3] = np.arange(frames)
    np.save(os.path.join(d, "poses.npy"), poses)
    with open(os.path.join(d, "intrinsics.json"), "w") as f:
      json.dump({"fx": 0.8, "fy": 1.0, "cx": 0.5, "cy": 0.5, "width": width, "height": height,
                 "model": "pinhole"}, f)
  lines = {s: [(f"seq_{s:03d}", n, "l") for n in range(1, frames - 1)] for s in range(sequences)}
  splits.write_split(splits.split_path(root, "train"), lines[0])
  splits.write_split(splits.split_path(root, "val"), lines[sequences - 1])
  splits.write_split(splits.split_path(root, "test"), lines[sequences - 1])
  return root


def make_scared_prepared(root, frames=5, height=32, width=40):
  """AF-SfMLearner layout: dataset1/keyframe1 with images 1..frames (1-based), splits, gt_depths.npz."""
  for n in range(1, frames + 1):
    write_rgb(os.path.join(root, "dataset1/keyframe1/image_02/data", splits.scared_image_name(n)),
              frame_image(1, n, height, width))
  lines = [("dataset1/keyframe1", n, "l") for n in (3, 2, 4)]
  splits.write_split(splits.split_path(root, "test"), lines)
  splits.write_split(splits.split_path(root, "train"), lines)
  gt = np.stack([np.full((height, width), 100.0 + n, np.float32) for _, n, _ in lines])
  np.savez_compressed(os.path.join(root, "splits", "gt_depths.npz"), data=gt)
  return root


def make_scared_raw(root, dataset=1, keyframe=1, frames=4, height=16, width=24):
  """Raw SCARED: dataset_N/keyframe_M/data/rgb.mp4 (left above right) and data/scene_points/*.tiff."""
  d = os.path.join(root, f"dataset_{dataset}", f"keyframe_{keyframe}", "data")
  os.makedirs(os.path.join(d, "scene_points"), exist_ok=True)
  writer = cv2.VideoWriter(os.path.join(d, "rgb.mp4"), cv2.VideoWriter_fourcc(*"mp4v"), 10, (width, 2 * height))
  for i in range(frames):
    left = frame_image(dataset, i + 1, height, width)
    right = np.zeros_like(left)
    writer.write(cv2.cvtColor(np.concatenate([left, right]), cv2.COLOR_RGB2BGR))
    points = np.zeros((2 * height, width, 3), np.float32)
    points[..., 0] = 10.0 + i           # cv2 channel 0 = the TIFF's third channel, Z
    points[..., 2] = -1.0               # X
    cv2.imwrite(os.path.join(d, "scene_points", f"scene_points{i:06d}.tiff"), points)
  writer.release()
  return root


def make_hamlyn_raw(root, sequences=(1, 14), frames=4, height=32, width=720):
  """Rectified Hamlyn: rectifiedNN/{image01,depth01}/NAME.{jpg,png}, intrinsics.txt (3x3 pixels)."""
  for s in sequences:
    d = os.path.join(root, f"rectified{s:02d}")
    for n in range(frames):
      image = frame_image(s, n, height, width)
      image[:, :, 2] = np.linspace(0, 255, width).astype(np.uint8)[None]   # columns, to check the crop
      write_rgb(os.path.join(d, "image01", f"{n:010d}.jpg"), image)
      write_rgb(os.path.join(d, "image02", f"{n:010d}.jpg"), image)
      depth = np.tile(np.arange(width, dtype=np.uint16), (height, 1))
      os.makedirs(os.path.join(d, "depth01"), exist_ok=True)
      cv2.imwrite(os.path.join(d, "depth01", f"{n:010d}.png"), depth)
    np.savetxt(os.path.join(d, "intrinsics.txt"), [[400.0, 0, width / 2], [0, 400.0, height / 2], [0, 0, 1]])
  return root


def write_intrinsics(path, width, height):
  with open(path, "w") as f:
    json.dump({"fx": 0.8, "fy": 1.0, "cx": 0.5, "cy": 0.5, "width": width, "height": height}, f)


def make_folder(root, frames=5, height=32, width=40):
  for n in range(frames):
    write_rgb(os.path.join(root, f"frame_{n:04d}.png"), frame_image(3, n, height, width))
  write_intrinsics(os.path.join(root, "intrinsics.json"), width, height)
  return root


def make_video(path, frames=5, height=32, width=48):
  os.makedirs(os.path.dirname(path), exist_ok=True)
  writer = cv2.VideoWriter(path, cv2.VideoWriter_fourcc(*"MJPG"), 10, (width, height))
  for n in range(frames):
    writer.write(cv2.cvtColor(frame_image(4, n, height, width), cv2.COLOR_RGB2BGR))
  writer.release()
  write_intrinsics(os.path.join(os.path.dirname(path), "intrinsics.json"), width, height)
  return path


def scope_disc(height, width, radius) -> np.ndarray:
  """bool [H, W]: a circular field of view centred in the frame (cut by its top and bottom when 2 r > H)."""
  v, u = np.mgrid[:height, :width]
  return (u - (width - 1) / 2) ** 2 + (v - (height - 1) / 2) ** 2 <= radius ** 2


def scope_frames(frames=8, height=96, width=128, radius=56, seed=0):
  """A scope's view: moving texture inside ``scope_disc`` (with a patch of tissue that is always dark), a black
  border with compression-like noise and a bright overlay in a corner. -> (uint8 RGB [N, H, W, 3], the disc)."""
  rng = np.random.default_rng(seed)
  disc = scope_disc(height, width, radius)
  overlay = np.zeros_like(disc)
  overlay[1:6, 1:7] = True                                          # 5x6: an opening does not remove it
  overlay &= ~scope_disc(height, width, radius + 3)
  texture = cv2.GaussianBlur(rng.uniform(40, 230, (height, width + 4 * frames, 3)).astype(np.float32), (0, 0), 2)
  out = []
  for n in range(frames):
    frame = texture[:, 4 * n:4 * n + width].copy()
    frame[height // 2 - 4:height // 2 + 4, width // 2 - 6:width // 2 + 6] = 5.0     # dark, but inside the view
    frame[~disc] = rng.integers(0, 6, (int((~disc).sum()), 3))
    frame[overlay] = 255.0                                                          # an overlay in the border
    out.append(np.clip(frame, 0, 255).astype(np.uint8))
  return np.stack(out), disc


def write_lossless_video(path, frames) -> str:
  """uint8 RGB frames -> an FFV1 .avi (lossless, so tests can compare pixels)."""
  os.makedirs(os.path.dirname(path), exist_ok=True)
  writer = cv2.VideoWriter(path, cv2.VideoWriter_fourcc(*"FFV1"), 10, (frames.shape[2], frames.shape[1]))
  for frame in frames:
    writer.write(cv2.cvtColor(frame, cv2.COLOR_RGB2BGR))
  writer.release()
  return path
