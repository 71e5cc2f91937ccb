"""The ``FrameSequenceDataset`` contract shared by every dataset.

An item (numpy) is the target frame and its neighbours at ``frame_offsets`` (default ``(0, -1, 1)``):
  ``images``      float32 [F, H, W, 3] in [0, 1], frame_offsets order, un-jittered (what the losses see)
  ``images_aug``  float32 [F, H, W, 3], the colour-jittered copy the networks see (== images without jitter)
  ``K``           float32 [3, 3] in pixels at (H, W)
  ``fov_mask``    uint8 [H, W, 1], 1 inside the field of view (all ones for a dataset without one): a pixel is
                  inside when every native pixel under it is
  ``index``       int, the item's index
and where the dataset has them (and ``ground_truth`` is on): ``depth_gt`` float32 [Hg, Wg] (mm, 0 invalid, at
the ground truth's own resolution, 0 outside the field of view), ``albedo_gt`` [H, W, 3], ``illumination_gt``
[H, W], ``pose_gt`` [F, 4, 4] (camera-to-world, so that ``T_t_to_s = inv(pose_s) @ pose_t``).

A subclass says where frames live (``frame_path``), the normalised K of a sequence (``camera``) and, optionally,
a crop, a field of view and ground truth. Frames are cropped, resized (area interpolation when shrinking) and K
and the field of view follow every step (see ``intrinsics``). Bad input (a missing frame, one of another size
than its sequence, an unreadable file) raises an error naming the file and the split line; with ``skip_bad``
missing frames drop their sample at construction, and every skip is counted in ``skipped`` (messages) and logged.
"""
import logging
import os

import numpy as np

from delightmono_jax.data import augment as augment_lib
from delightmono_jax.data import image_io
from delightmono_jax.data import intrinsics
from delightmono_jax.data import splits
from delightmono_jax.data.splits import Sample

_log = logging.getLogger(__name__)
ENHANCED_CACHE_BYTES = 2 << 30
_MIRROR = np.diag([-1.0, 1.0, 1.0, 1.0]).astype(np.float32)


class FrameSequenceDataset:
  """Random-access dataset of frame snippets; ``len(ds)``, ``ds[i] -> item`` (see the module docstring)."""

  def __init__(self, samples: list[Sample], height: int, width: int, frame_offsets=(0, -1, 1),
               augment: bool = False, ground_truth: bool = False, skip_bad: bool = False, poses: bool = False):
    if height <= 0 or width <= 0:
      raise ValueError(f"height and width must be positive, got {height}x{width}")
    if 0 not in frame_offsets:
      raise ValueError(f"frame_offsets must contain 0 (the target frame), got {tuple(frame_offsets)}")
    self.height, self.width = int(height), int(width)
    self.frame_offsets = tuple(int(o) for o in frame_offsets)
    self.augment, self.ground_truth, self.skip_bad = bool(augment), bool(ground_truth), bool(skip_bad)
    self.poses = bool(poses)   # pose_gt in every item, ground truth or not (training on the dataset's poses)
    self.skipped: list[str] = []
    self.enhancer = None   # data/enhance.Enhancer (see enhance_with)
    self._enhanced: dict[tuple, np.ndarray] = {}
    self._sizes: dict[str, tuple[int, int]] = {}
    self.samples = [s for s in samples if self._frames_exist(s)]
    if self.skipped:
      _log.warning("%s: skipped %d sample(s) with missing frames (first: %s)",
                   type(self).__name__, len(self.skipped), self.skipped[0])
    if not self.samples:
      raise ValueError(f"{type(self).__name__}: no usable samples ({len(samples)} listed, "
                       f"{len(self.skipped)} skipped as bad)")

  # --- what a dataset defines -------------------------------------------------------------------------------
  def frame_path(self, sequence: str, frame: int, side: str) -> str:
    raise NotImplementedError

  def camera(self, sequence: str) -> np.ndarray:
    """Normalised K [3, 3] of a sequence."""
    raise NotImplementedError

  def crop_box(self, sequence: str, height: int, width: int):
    """``(x0, y0, x1, y1)`` to crop native frames to, or None."""
    return None

  def fov_mask(self, sequence: str) -> np.ndarray | None:
    """The field of view of the native frames (bool [h, w], True where the scene is imaged), or None: all of it."""
    return None

  def ground_truth_of(self, sample: Sample) -> dict:
    """Native-resolution ground truth of a sample (before resize/flip; ``depth_gt`` is kept as is, cropped like
    the frames)."""
    return {}

  def ground_truth_file(self, sample: Sample) -> str:
    """Where the sample's ground-truth depth is read from (for messages)."""
    return "(no ground truth)"

  def read_frame(self, sequence: str, frame: int, side: str, where: str) -> np.ndarray:
    return image_io.read_rgb(self.frame_path(sequence, frame, side), where)

  def frame_exists(self, sequence: str, frame: int, side: str) -> bool:
    return os.path.isfile(self.frame_path(sequence, frame, side))

  def poses_of(self, sample: Sample) -> np.ndarray:
    """``[F, 4, 4]`` camera-to-world poses of the sample's frames (``frame_offsets`` order)."""
    raise ValueError(f"{type(self).__name__} has no ground-truth poses ({sample.where()}); "
                     "train.pose_source=ground_truth needs a dataset with poses (the synthetic endoscope)")

  def reference_size(self, sequence: str) -> tuple[int, int]:
    """(height, width) every frame of ``sequence`` must have: by default that of its first listed frame."""
    if sequence not in self._sizes:
      first = min((s for s in self.samples if s.sequence == sequence), key=lambda s: s.frame)
      self._sizes[sequence] = self.read_frame(sequence, first.frame, first.side, first.where()).shape[:2]
    return self._sizes[sequence]

  def enhance_with(self, enhancer) -> "FrameSequenceDataset":
    """Every frame enhanced by ``enhancer`` (``data.enhance.from_config``'s; None: none) after the crop and resize,
    before augmentation; each frame is enhanced once and kept (uint8 at the dataset's resolution, up to
    ``ENHANCED_CACHE_BYTES``)."""
    self.enhancer = enhancer
    self._enhanced = {}
    return self

  # --- the contract ---------------------------------------------------------------------------------------
  def __len__(self) -> int:
    return len(self.samples)

  def __getitem__(self, index: int) -> dict:
    """The item; augmented (with a per-index draw) when the dataset augments. Pipelines call ``sample``."""
    return self.sample(index, np.random.default_rng(index) if self.augment else None)

  def sample(self, index: int, rng: np.random.Generator | None = None, uint8: bool = False) -> dict:
    """Item ``index``; ``rng`` draws the augmentation (None: none). ``uint8`` returns images as uint8."""
    s = self.samples[index]
    frames = self._read_snippet(s)
    h0, w0 = frames.shape[1:3]
    k = intrinsics.normalised_to_pixels(self.camera(s.sequence), h0, w0)
    box = self.crop_box(s.sequence, h0, w0)
    fov = self.fov_mask(s.sequence)
    if box is not None:
      x0, y0, x1, y1 = box
      frames = frames[:, y0:y1, x0:x1]
      k = intrinsics.crop_intrinsics(k, x0, y0)
      fov = None if fov is None else fov[y0:y1, x0:x1]
    cropped_hw = frames.shape[1:3]
    k = intrinsics.resize_intrinsics(k, cropped_hw, (self.height, self.width))
    frames = np.stack([image_io.resize(f, self.height, self.width) for f in frames])
    if self.enhancer is not None:
      frames = self._enhance(s, frames)
    fov_item = (np.ones((self.height, self.width), bool) if fov is None
                else image_io.resize_mask(fov, self.height, self.width))
    item = {"K": k, "fov_mask": fov_item.astype(np.uint8)[..., None], "index": np.int64(index)}
    if self.ground_truth:
      item.update(self._ground_truth(s, cropped_hw, fov))
    if self.poses and "pose_gt" not in item:
      item["pose_gt"] = self.poses_of(s)
    draw = augment_lib.draw(rng) if rng is not None else None
    if draw is not None and draw.flip:
      frames = augment_lib.flip_horizontal(frames, 2)
      item["K"] = intrinsics.flip_intrinsics(item["K"], self.width)
      item["fov_mask"] = augment_lib.flip_horizontal(item["fov_mask"], 1)
      item.update(_flip_ground_truth(item))
    jitter = None if draw is None else draw.jitter
    if uint8:
      item["images"] = frames
      item["images_aug"] = frames if jitter is None else np.round(
          augment_lib.color_jitter(frames.astype(np.float32) / 255.0, jitter) * 255.0).astype(np.uint8)
      return item
    images = frames.astype(np.float32) / 255.0
    item["images"] = images
    item["images_aug"] = images if jitter is None else augment_lib.color_jitter(images, jitter)
    return item

  # --- internals ------------------------------------------------------------------------------------------
  def _frames_exist(self, s: Sample) -> bool:
    for o in self.frame_offsets:
      if not self.frame_exists(s.sequence, s.frame + o, s.side):
        message = (f"{s.where()}: frame {self.frame_path(s.sequence, s.frame + o, s.side)!r} (sequence "
                   f"{s.sequence!r}, frame {s.frame} {o:+d}) does not exist")
        if not self.skip_bad:
          raise FileNotFoundError(message)
        self.skipped.append(message)
        return False
    return True

  def _read_snippet(self, s: Sample) -> np.ndarray:
    expected = self.reference_size(s.sequence)
    frames = []
    for o in self.frame_offsets:
      frame = self.read_frame(s.sequence, s.frame + o, s.side, s.where())
      if frame.shape[:2] != tuple(expected):
        raise ValueError(f"{s.where()}: frame {self.frame_path(s.sequence, s.frame + o, s.side)!r} is "
                         f"{frame.shape[0]}x{frame.shape[1]}, but sequence {s.sequence!r} has "
                         f"{expected[0]}x{expected[1]} frames")
      frames.append(frame)
    return np.stack(frames)

  def _enhance(self, s: Sample, frames: np.ndarray) -> np.ndarray:
    keys = [(s.sequence, s.frame + o, s.side) for o in self.frame_offsets]
    missing = [i for i, key in enumerate(keys) if key not in self._enhanced]
    fresh = dict(zip((keys[i] for i in missing), self.enhancer(frames[missing]))) if missing else {}
    if len(self._enhanced) * frames[0].nbytes < ENHANCED_CACHE_BYTES:
      self._enhanced.update(fresh)
    return np.stack([fresh[key] if key in fresh else self._enhanced[key] for key in keys])

  def _ground_truth(self, s: Sample, frame_hw, fov) -> dict:
    gt = dict(self.ground_truth_of(s))
    if "depth_gt" in gt and np.shape(gt["depth_gt"]) != tuple(frame_hw):
      raise ValueError(f"{s.where()}: ground-truth depth in {self.ground_truth_file(s)!r} is "
                       f"{'x'.join(map(str, np.shape(gt['depth_gt'])))} (HxW), but the frames of sequence "
                       f"{s.sequence!r} are {frame_hw[0]}x{frame_hw[1]}")
    if "depth_gt" in gt and fov is not None:
      gt["depth_gt"] = np.where(fov, gt["depth_gt"], 0.0).astype(np.float32)
    for key, channels in (("albedo_gt", 3), ("illumination_gt", 1)):
      if key in gt:
        value = image_io.resize(np.asarray(gt[key], np.float32), self.height, self.width)
        gt[key] = value.reshape(self.height, self.width, channels) if channels == 3 else value
    return gt


class SplitDataset(FrameSequenceDataset):
  """A dataset rooted at ``root`` whose samples are the lines of ``root/splits/{split}_files.txt``."""

  def __init__(self, root: str, split: str, height: int, width: int, frame_offsets=(0, -1, 1),
               augment: bool = False, ground_truth: bool = False, skip_bad: bool = False, poses: bool = False):
    self.root, self.split = root, split
    self.split_file = splits.split_path(root, split)
    self._cameras = {}
    samples = splits.read_split(self.split_file)
    self.listed = len(samples)      # the split's lines, before any skip
    super().__init__(samples, height, width, frame_offsets, augment, ground_truth, skip_bad, poses)

  def intrinsics_json(self, sequence: str):
    """``root/sequence/intrinsics.json`` -> (normalised K, (height, width)), read once."""
    if sequence not in self._cameras:
      path = os.path.join(self.root, sequence, "intrinsics.json")
      self._cameras[sequence] = image_io.read_intrinsics_json(path)
    return self._cameras[sequence]


def _flip_ground_truth(item: dict) -> dict:
  flipped = {k: augment_lib.flip_horizontal(item[k], 1) for k in ("depth_gt", "albedo_gt", "illumination_gt")
             if k in item}
  if "pose_gt" in item:   # the mirrored world seen by mirrored cameras: M T M with M = diag(-1, 1, 1, 1)
    flipped["pose_gt"] = (_MIRROR @ item["pose_gt"] @ _MIRROR).astype(np.float32)
  return flipped
