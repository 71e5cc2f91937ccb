"""Hamlyn (rectified, as EndoDAC uses it), in the layout ``delightmono prepare hamlyn`` writes.

``DIR/rectifiedNN/image01/{n:010d}.jpg`` (left; ``image02`` right), ``depth01/{n:010d}.png`` (uint16 mm),
``intrinsics.json`` (normalised, at the native rectified size), splits ``DIR/splits/{split}_files.txt`` with
lines ``rectifiedNN<TAB>n<TAB>l``. As EndoDAC does, frames and depth of sequences numbered above 13 are cropped
to columns 180:590 (K's principal point follows the crop).
"""
import os

from delightmono_jax.data import image_io
from delightmono_jax.data import splits
from delightmono_jax.data.sequence import SplitDataset

LONG_SEQUENCE_CROP_X = (180, 590)
_SIDES = {"l": "01", "r": "02"}


class HamlynDataset(SplitDataset):

  def _file(self, sequence, kind, side, frame, ext):
    if side not in _SIDES:
      raise ValueError(f"Hamlyn side must be one of {sorted(_SIDES)}, got {side!r}")
    return os.path.join(self.root, sequence, f"{kind}{_SIDES[side]}", splits.hamlyn_frame_name(frame) + ext)

  def frame_path(self, sequence, frame, side):
    return self._file(sequence, "image", side, frame, ".jpg")

  def camera(self, sequence):
    return self.intrinsics_json(sequence)[0]

  def crop_box(self, sequence, height, width):
    if splits.hamlyn_sequence_number(sequence) <= 13:
      return None
    x0, x1 = LONG_SEQUENCE_CROP_X
    return x0, 0, x1, height

  def ground_truth_file(self, sample):
    return self._file(sample.sequence, "depth", sample.side, sample.frame, ".png")

  def ground_truth_of(self, sample):
    depth = image_io.read_depth_png(self.ground_truth_file(sample))
    box = self.crop_box(sample.sequence, *depth.shape)
    if box is not None:
      depth = depth[:, box[0]:box[2]]
    return {"depth_gt": depth}
