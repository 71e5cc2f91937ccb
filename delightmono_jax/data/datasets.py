"""``build_dataset``: one entry point for every kind of dataset."""
from delightmono_jax.data.folder import FolderDataset
from delightmono_jax.data.hamlyn import HamlynDataset
from delightmono_jax.data.scared import ScaredDataset
from delightmono_jax.data.sequence import FrameSequenceDataset
from delightmono_jax.data.synthetic_frames import SyntheticDataset

KINDS = {"synthetic": SyntheticDataset, "scared": ScaredDataset, "hamlyn": HamlynDataset, "folder": FolderDataset}


def build_dataset(kind: str, path: str, split: str, height: int, width: int, frame_offsets=(0, -1, 1),
                  augment: bool = False, ground_truth: bool | None = None, skip_bad: bool = False,
                  **kwargs) -> FrameSequenceDataset:
  """``kind`` in synthetic | scared | hamlyn | folder; ``path`` the dataset root (folder: frames or a video).

  ``split`` names ``path/splits/{split}_files.txt`` (ignored by folder). ``ground_truth`` (default: every split
  but ``train``) loads depth/albedo/illumination/pose where the dataset has them (folder: then the samples are the
  frames with a depth file, where there are any). ``kwargs`` go to the class (folder: ``intrinsics_file``).
  """
  if kind not in KINDS:
    raise ValueError(f"dataset kind {kind!r} is unknown; expected one of {', '.join(KINDS)}")
  if not path:
    raise ValueError(f"dataset path is empty for kind {kind!r}; give the prepared dataset's folder")
  if ground_truth is None:
    ground_truth = split != "train"
  if kind == "folder":
    return FolderDataset(path, height, width, frame_offsets, augment, skip_bad=skip_bad, ground_truth=ground_truth,
                         **kwargs)
  return KINDS[kind](path, split, height, width, frame_offsets, augment, ground_truth, skip_bad, **kwargs)
