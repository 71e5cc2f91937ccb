"""The built-in synthetic endoscope on disk (layout in ``data/synthetic/__init__.py`` and docs/data_and_evaluation.md).

``DIR/seq_000/rgb/{i:06d}.png``, ``intrinsics.json``, ``depth/{i:06d}.npy`` (mm, 0 invalid),
``maps/{i:06d}.npz`` (albedo, illumination, ...), ``poses.npy`` (camera-to-world [N, 4, 4]);
split lines ``seq_000<TAB>17<TAB>l`` with 0-based frame indices.
"""
import os

import numpy as np

from delightmono_jax.data import image_io, splits
from delightmono_jax.data.sequence import SplitDataset


class SyntheticDataset(SplitDataset):

  def _file(self, sequence, folder, frame, ext):
    return os.path.join(self.root, sequence, folder, splits.synthetic_frame_name(frame) + ext)

  def frame_path(self, sequence, frame, side):
    return self._file(sequence, "rgb", frame, ".png")

  def camera(self, sequence):
    return self.intrinsics_json(sequence)[0]

  def reference_size(self, sequence):
    return self.intrinsics_json(sequence)[1]

  def ground_truth_file(self, sample):
    return self._file(sample.sequence, "depth", sample.frame, ".npy")

  def ground_truth_of(self, sample):
    seq, n = sample.sequence, sample.frame
    gt = {"depth_gt": image_io.read_npy(self.ground_truth_file(sample), "ground-truth depth").astype(np.float32)}
    maps_path = self._file(seq, "maps", n, ".npz")
    if os.path.isfile(maps_path):
      maps = image_io.read_npz(maps_path, ("albedo", "illumination"), "ground-truth maps")
      gt["albedo_gt"] = maps["albedo"].astype(np.float32)
      gt["illumination_gt"] = maps["illumination"].astype(np.float32)
    if os.path.isfile(os.path.join(self.root, seq, "poses.npy")):
      gt["pose_gt"] = self.poses_of(sample)
    return gt

  def poses_of(self, sample):
    poses = image_io.read_npy(os.path.join(self.root, sample.sequence, "poses.npy"), "ground-truth poses",
                              mmap_mode="r")
    return np.stack([poses[sample.frame + o] for o in self.frame_offsets]).astype(np.float32)
