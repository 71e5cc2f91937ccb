"""A user's own frames: a folder of images or a video file (read with OpenCV), with an ``intrinsics.json``.

``intrinsics.json``: ``fx, fy, cx, cy`` normalised (row 0 / width, row 1 / height) and the ``width, height`` they
were measured at (``"normalized": false`` for pixels). Frames may be stored at another size of the same aspect
ratio. Every frame whose neighbours at ``frame_offsets`` exist is a sample (frame = 0-based rank in name order, or
the video frame index). Beside the frames (in the folder, or beside the video) the dataset reads:

  intrinsics.json         the camera (the default intrinsics file)
  mask.png                the field of view (white inside, the frames' size); without it the field of view is
                          estimated from the frames (``fov_mask``)
  depth/NAME.npy|.png     optional ground-truth depth per frame NAME (the image's stem, or ``{i:06d}`` for a
                          video): float ``.npy`` or 16-bit PNG at 256 per unit, 0 = invalid, sparse allowed, at
                          the frames' size; with ``ground_truth`` the samples are the frames that have one
  poses.npy               optional camera-to-world poses [N, 4, 4], one per frame
"""
import os

import numpy as np

from delightmono_jax.data import fov_mask, image_io, intrinsics
from delightmono_jax.data import splits
from delightmono_jax.data import video as video_lib
from delightmono_jax.data.sequence import FrameSequenceDataset

IMAGE_EXTENSIONS = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff")


def list_frames(folder: str) -> list[str]:
  """The images of a folder in name order, except its field-of-view mask."""
  return sorted(os.path.join(folder, f) for f in os.listdir(folder)
                if f.lower().endswith(IMAGE_EXTENSIONS) and f != fov_mask.MASK_FILE)


def read_frames(files: list[str], first: str, on_bad=None):
  """(file, uint8 RGB image) of ``files``, each checked to have the size of the image ``first``. A file that cannot
  be decoded or has another size raises ValueError naming it, or with ``on_bad(message)`` is passed to it and left
  out."""
  expected = None
  for file in files:
    try:
      image = image_io.read_rgb(file)
      expected = expected or (image.shape if file == first else image_io.read_rgb(first).shape)
      if image.shape != expected:
        raise ValueError(f"folder {os.path.dirname(file)!r}: {os.path.basename(file)} is {image.shape[1]}x"
                         f"{image.shape[0]} but {os.path.basename(first)} is {expected[1]}x{expected[0]}; every "
                         "frame of a folder must have the same size")
    except (OSError, ValueError) as error:
      if on_bad is None:
        raise
      on_bad(str(error))
      continue
    yield file, image


def frames_fov_mask(path: str, files: list[str], skip_bad: bool = False) -> tuple[np.ndarray, str]:
  """The field of view of a video (``files`` empty) or of the image ``files`` of a folder: the ``mask.png`` beside
  them, else estimated from up to ``fov_mask.MAX_SAMPLES`` frames (``skip_bad``: those that can be read).
  -> (mask, where it came from)."""
  base = os.path.dirname(os.path.abspath(path)) if not files else path
  mask_file = os.path.join(base, fov_mask.MASK_FILE)
  first = image_io.read_rgb(files[0]) if files else next(fov_mask.video_frames(path, 1), None)
  if os.path.isfile(mask_file):
    return fov_mask.read(mask_file, None if first is None else first.shape[:2]), mask_file
  if files:
    sample = [files[i] for i in fov_mask.evenly_spaced(len(files))]
    frames = (image for _, image in read_frames(sample, files[0], (lambda _: None) if skip_bad else None))
  else:
    frames = fov_mask.video_frames(path)
  return fov_mask.estimate(frames, path), f"estimated from the frames of {path}"


class FolderDataset(FrameSequenceDataset):

  def __init__(self, path: str, height: int, width: int, frame_offsets=(0, -1, 1), augment: bool = False,
               intrinsics_file: str | None = None, skip_bad: bool = False, ground_truth: bool = False):
    if not os.path.exists(path):
      raise FileNotFoundError(f"frame folder or video {path!r} does not exist")
    self.path = path
    self.is_video = os.path.isfile(path)
    self.base = os.path.dirname(os.path.abspath(path)) if self.is_video else path
    self.intrinsics_file = intrinsics_file or os.path.join(self.base, "intrinsics.json")
    self.k_norm, self.measured_hw = image_io.read_intrinsics_json(self.intrinsics_file)
    self.files = [] if self.is_video else list_frames(path)
    count = video_lib.probe(path).count if self.is_video else len(self.files)
    if count == 0:
      raise ValueError(f"{path!r} holds no frames (images: {', '.join(IMAGE_EXTENSIONS)}, or a video file)")
    self._count = count
    self.names = [f"{i:06d}" for i in range(count)] if self.is_video else [
        os.path.splitext(os.path.basename(f))[0] for f in self.files]
    self.mask, self.mask_source = frames_fov_mask(path, self.files)
    targets = splits.frames_with_neighbours(range(count), frame_offsets)
    self.camera_poses = None
    if ground_truth:
      targets = [n for n in targets if self._depth_file(n)] or targets
      self.camera_poses = self._read_poses()
    name = os.path.basename(os.path.normpath(path))
    samples = [splits.Sample(name, n, "l", path, n + 1, n) for n in targets]
    super().__init__(samples, height, width, frame_offsets, augment, ground_truth, skip_bad)

  def frame_path(self, sequence, frame, side):
    return self.path if self.is_video else self.files[frame]

  def frame_exists(self, sequence, frame, side):
    return 0 <= frame < self._count and (self.is_video or os.path.isfile(self.files[frame]))

  def read_frame(self, sequence, frame, side, where):
    if self.is_video:
      return video_lib.read_frame(self.path, frame)
    return image_io.read_rgb(self.files[frame], where)

  def reference_size(self, sequence):
    size = super().reference_size(sequence)
    mh, mw = self.measured_hw
    if not intrinsics.same_aspect(size, self.measured_hw):
      raise ValueError(f"{self.path!r}: frames are {size[0]}x{size[1]}, but intrinsics file "
                       f"{self.intrinsics_file!r} was measured at {mh}x{mw} (another aspect ratio: "
                       f"cropped frames need their own intrinsics)")
    return size

  def camera(self, sequence):
    return self.k_norm

  def fov_mask(self, sequence):
    return self.mask

  # --- ground truth ---------------------------------------------------------------------------------------
  def _depth_stem(self, frame: int) -> str:
    return os.path.join(self.base, "depth", self.names[frame])

  def _depth_file(self, frame: int) -> str | None:
    stem = self._depth_stem(frame)
    return next((stem + ext for ext in image_io.DEPTH_EXTENSIONS if os.path.isfile(stem + ext)), None)

  def _read_poses(self):
    path = os.path.join(self.base, "poses.npy")
    if not os.path.isfile(path):
      return None
    poses = image_io.read_npy(path, "ground-truth poses")
    if poses.shape != (self._count, 4, 4) or not np.isfinite(poses).all():
      raise ValueError(f"ground-truth poses {path!r}: shape {poses.shape}, expected finite camera-to-world poses "
                       f"[{self._count}, 4, 4], one per frame of {self.path!r}")
    return poses.astype(np.float32)

  def ground_truth_file(self, sample):
    return self._depth_file(sample.frame) or f"{self._depth_stem(sample.frame)}.npy (or .png)"

  def ground_truth_of(self, sample):
    gt = {}
    if self._depth_file(sample.frame):
      gt["depth_gt"] = image_io.read_depth_file(self._depth_stem(sample.frame))
    if self.camera_poses is not None:
      gt["pose_gt"] = np.stack([self.camera_poses[sample.frame + o] for o in self.frame_offsets])
    return gt
