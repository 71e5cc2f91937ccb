"""SCARED (EndoVis 2019) in the AF-SfMLearner layout.

``DIR/datasetN/keyframeM/image_02/data/{n:010d}.png`` (left view; ``image_03`` for side ``r``), split files
``DIR/splits/{split}_files.txt`` with lines ``datasetN/keyframeM<TAB>n<TAB>l`` (n 1-based, see ``splits``), and
the test split's ground truth ``DIR/splits/gt_depths.npz`` (key ``data``, one Z map in mm per split line, in
order). K normalised [[0.82, 0, 0.5], [0, 1.02, 0.5]] (AF-SfMLearner), native frames 1280x1024.
"""
import os

import numpy as np

from delightmono_jax.data import image_io, intrinsics
from delightmono_jax.data import splits
from delightmono_jax.data.sequence import SplitDataset

SCARED_K = intrinsics.matrix(0.82, 1.02, 0.5, 0.5)
_SIDES = {"l": 2, "2": 2, "r": 3, "3": 3}


def gt_depths_path(root: str, split: str) -> str:
  name = "gt_depths.npz" if split == "test" else f"{split}_gt_depths.npz"
  return os.path.join(root, "splits", name)


class ScaredDataset(SplitDataset):

  def __init__(self, *args, **kwargs):
    self._gt = None
    super().__init__(*args, **kwargs)

  def frame_path(self, sequence, frame, side):
    if side not in _SIDES:
      raise ValueError(f"SCARED side must be one of {sorted(_SIDES)}, got {side!r}")
    return os.path.join(self.root, sequence, f"image_0{_SIDES[side]}", "data", splits.scared_image_name(frame))

  def camera(self, sequence):
    return SCARED_K

  def ground_truth_file(self, sample):
    return gt_depths_path(self.root, self.split)

  def ground_truth_of(self, sample):
    path = self.ground_truth_file(sample)
    if not os.path.isfile(path):
      return {}
    if self._gt is None:
      gt = image_io.read_npz(path, ("data",), "ground-truth file")["data"]
      if gt.ndim != 3:
        raise ValueError(f"ground-truth file {path!r}: 'data' has shape {gt.shape}, expected [N, H, W] (one depth "
                         "map per split line)")
      if len(gt) != self.listed:
        raise ValueError(f"ground-truth file {path!r} holds {len(gt)} depth maps, but split file "
                         f"{self.split_file!r} lists {self.listed} samples (one map per line, in order)")
      self._gt = gt
    return {"depth_gt": np.asarray(self._gt[sample.position], np.float32)}
