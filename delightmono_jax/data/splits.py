"""Split files and the frame-numbering rules of every dataset, written once.

A split file is data: one sample per line, ``sequence<TAB>frame<TAB>side`` (``dataset1/keyframe3\t242\tl``).
Fields may be separated by any whitespace (the community's SCARED files mix tabs and spaces); the side defaults
to ``l``; blank lines and lines starting with ``#`` are ignored.

Numbering rules:
  - SCARED (AF-SfMLearner layout): the split's frame ``n`` is 1-based and names the image ``{n:010d}.png``;
    video frame ``i`` (0-based) becomes image ``n = i + 1``; its ground truth is ``scene_points{n-1:06d}.tiff``
    (0-based), and ``gt_depths.npz`` holds the test split's depths in split-line order.
    The raw keyframes of datasets 8 and 9 are numbered from 0; the community shifts them by one
    (``dataset_8/keyframe_0`` -> ``dataset8/keyframe1``) so that every dataset's keyframes start at 1.
  - Synthetic: the split's frame is the 0-based frame index, files ``{i:06d}.png`` / ``.npy`` / ``.npz``.
  - Hamlyn (as prepared here) and folders: 0-based or file-stem frame numbers, files ``{n:010d}`` / ``{i:06d}``.
"""
import dataclasses
import os
import re


@dataclasses.dataclass(frozen=True)
class Sample:
  """One split line: the target frame of a sample. ``line`` is 1-based in ``file`` (for error messages);
  ``position`` is the 0-based rank among the file's samples (the row of ``gt_depths.npz``)."""
  sequence: str
  frame: int
  side: str = "l"
  file: str = ""
  line: int = 0
  position: int = 0

  def where(self) -> str:
    return f"{self.file}:{self.line}" if self.file else f"sample {self.sequence} {self.frame}"


def read_split(path: str) -> list[Sample]:
  """Parses a split file; raises with ``file:line`` on a malformed line."""
  if not os.path.isfile(path):
    raise FileNotFoundError(f"split file {path!r} does not exist")
  samples = []
  with open(path) as f:
    for number, raw in enumerate(f, start=1):
      text = raw.strip()
      if not text or text.startswith("#"):
        continue
      fields = text.split()
      if len(fields) not in (2, 3) or not re.fullmatch(r"-?\d+", fields[1]):
        raise ValueError(f"{path}:{number}: expected 'sequence<TAB>frame<TAB>side' with an integer frame, "
                         f"got {raw.rstrip()!r}")
      side = fields[2] if len(fields) == 3 else "l"
      samples.append(Sample(fields[0], int(fields[1]), side, path, number, len(samples)))
  return samples


def write_split(path: str, samples) -> None:
  """Writes ``(sequence, frame, side)`` triples (or Samples) one per line, tab separated."""
  os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
  with open(path, "w") as f:
    for s in samples:
      sequence, frame, side = (s.sequence, s.frame, s.side) if isinstance(s, Sample) else s
      f.write(f"{sequence}\t{int(frame)}\t{side}\n")


def split_path(root: str, split: str) -> str:
  """``root/splits/{split}_files.txt`` (the layout of every dataset here)."""
  return os.path.join(root, "splits", f"{split}_files.txt")


def frames_with_neighbours(frames, offsets) -> list[int]:
  """The frames ``n`` of a sorted collection for which every ``n + offset`` exists too."""
  present = set(frames)
  return [n for n in sorted(present) if all(n + o in present for o in offsets)]


# SCARED (AF-SfMLearner layout).
def scared_image_name(n: int) -> str:
  return f"{n:010d}.png"


def scared_gt_name(n: int) -> str:
  return f"scene_points{n - 1:06d}.tiff"


def scared_frame_from_video_index(i: int) -> int:
  return i + 1


def scared_sequence_name(dataset: int, keyframe: int) -> str:
  """The community's folder name for raw ``dataset_{dataset}/keyframe_{keyframe}`` (8 and 9 shifted by one)."""
  shift = 1 if dataset in (8, 9) else 0
  return f"dataset{dataset}/keyframe{keyframe + shift}"


# Synthetic (layout: docs/data_and_evaluation.md) and folders.
def synthetic_frame_name(i: int) -> str:
  return f"{i:06d}"


# Hamlyn as prepared by `delightmono prepare hamlyn`.
def hamlyn_frame_name(n: int) -> str:
  return f"{n:010d}"


def hamlyn_sequence_number(sequence: str) -> int:
  """``rectified14`` -> 14 (EndoDAC reads the last two characters)."""
  match = re.search(r"(\d+)$", sequence)
  if match is None:
    raise ValueError(f"Hamlyn sequence name {sequence!r} does not end in a number (expected 'rectifiedNN')")
  return int(match.group(1))
