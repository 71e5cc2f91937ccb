"""Converting raw SCARED, Hamlyn and a user's video into the layouts the datasets read.

SCARED: ``RAW/.../dataset_N/keyframe_M/data/rgb.mp4`` (left view stacked above the right one) and
``data/scene_points/scene_points{i:06d}.tiff`` (or ``data/scene_points.tar.gz``) -> ``OUT/datasetN/keyframeM/
image_02/data/{i+1:010d}.png`` (left view), split files, and ``OUT/splits/gt_depths.npz`` (Z in mm of the test
split's frames, in split order). Keyframes of datasets 8 and 9 are shifted by one as the community does.
Hamlyn: ``RAW/rectifiedNN/{image01,image02,depth01}/NAME`` + ``intrinsics.txt`` (3x3 pixels) -> ``OUT/rectifiedNN/
{image01,image02}/{n:010d}.jpg``, ``depth01/{n:010d}.png``, ``intrinsics.json``, split files.
A user's video: see ``prepare_video``.
"""
import contextlib
import dataclasses
import logging
import os
import re
import shutil
import tarfile
import tempfile

import numpy as np

from delightmono_jax.data import image_io
from delightmono_jax.data import video as video_lib
from delightmono_jax.data import intrinsics
from delightmono_jax.data import splits
from delightmono_jax.progress import Progress

_log = logging.getLogger(__name__)
# AF-SfMLearner's test keyframes; the rest of the keyframes are split into train and val.
DEFAULT_SCARED_TEST = ("dataset1/keyframe3", "dataset2/keyframe4", "dataset3/keyframe4", "dataset4/keyframe4",
                       "dataset5/keyframe4", "dataset6/keyframe4", "dataset7/keyframe4")


@dataclasses.dataclass
class Report:
  """What a preparation wrote, and what it skipped (with reasons)."""
  sequences: int = 0
  frames: int = 0
  split_lines: dict = dataclasses.field(default_factory=dict)
  skipped: list = dataclasses.field(default_factory=list)
  notes: list = dataclasses.field(default_factory=list)     # what was found or assumed, one line each

  def summary(self) -> str:
    lines = ", ".join(f"{k}: {v}" for k, v in self.split_lines.items())
    return (f"{self.sequences} sequence(s), {self.frames} frame(s); " + (f"split lines {lines}; " if lines else "")
            + f"{len(self.skipped)} bad item(s) skipped")


def bad_item(report: Report, skip_bad: bool, message: str, error=ValueError):
  if not skip_bad:
    raise error(message)
  report.skipped.append(message)
  _log.warning("skipped: %s", message)


def check_out(out: str, overwrite: bool = False, flag: str = "") -> None:
  """A non-empty ``out`` is refused unless ``overwrite`` (a second run into it would mix its frames and splits with
  the earlier ones); ``flag``: how the command lets the user overwrite, if it can."""
  entries = sorted(os.listdir(out)) if os.path.isdir(out) else []
  if entries and not overwrite:
    raise FileExistsError(f"--out {out!r} is not empty ({len(entries)} entries, e.g. {entries[0]!r}); choose an empty "
                          f"folder{', or pass ' + flag if flag else ''}")


@contextlib.contextmanager
def _new_out(out: str):
  """Refuses a non-empty ``out``; if the block fails, removes what it wrote there, so that a failed run leaves no
  tree that looks prepared and a rerun finds ``out`` empty."""
  check_out(out)
  existed = os.path.isdir(out)
  try:
    yield
  except BaseException:
    for name in os.listdir(out) if existed else []:
      path = os.path.join(out, name)
      shutil.rmtree(path) if os.path.isdir(path) and not os.path.islink(path) else os.remove(path)
    if not existed:
      shutil.rmtree(out, ignore_errors=True)
    raise


def _link_or_copy(source: str, target: str) -> None:
  os.makedirs(os.path.dirname(target), exist_ok=True)
  if os.path.exists(target):
    os.remove(target)
  try:
    os.link(source, target)
  except OSError:
    shutil.copyfile(source, target)


def _write_trainval_test(out: str, report: Report, frames_by_sequence: dict, test_sequences, val_every: int,
                         test_frames_by_sequence=None) -> dict:
  """train/val: frames with both neighbours outside the test sequences (every ``val_every``-th to val);
  test: every frame of the test sequences (``test_frames_by_sequence`` restricts them, e.g. to those with gt)."""
  lines = {"train": [], "val": [], "test": []}
  for seq in sorted(frames_by_sequence):
    frames = frames_by_sequence[seq]
    if seq in test_sequences:
      allowed = set(test_frames_by_sequence[seq]) if test_frames_by_sequence else set(frames)
      lines["test"] += [(seq, n, "l") for n in sorted(set(frames) & allowed)]
      continue
    for k, n in enumerate(splits.frames_with_neighbours(frames, (-1, 1))):
      lines["val" if val_every and k % val_every == val_every - 1 else "train"].append((seq, n, "l"))
  for name, rows in lines.items():
    splits.write_split(splits.split_path(out, name), rows)
    report.split_lines[name] = len(rows)
  return lines


# --- SCARED -------------------------------------------------------------------------------------------------
def find_scared_keyframes(raw: str) -> list[tuple[int, int, str]]:
  """(dataset, keyframe, path of the keyframe folder) for every ``dataset_N/keyframe_M`` under ``raw``."""
  found = []
  for directory, subdirs, _ in os.walk(raw):
    parent = re.fullmatch(r"dataset_?(\d+)", os.path.basename(directory))
    if parent is None:
      continue
    for sub in subdirs:
      match = re.fullmatch(r"keyframe_?(\d+)", sub)
      if match:
        found.append((int(parent.group(1)), int(match.group(1)), os.path.join(directory, sub)))
  return sorted(found)


def _scene_points_dir(data: str, scratch: str):
  folder = os.path.join(data, "scene_points")
  if os.path.isdir(folder):
    return folder
  archive = os.path.join(data, "scene_points.tar.gz")
  if os.path.isfile(archive):
    target = tempfile.mkdtemp(dir=scratch)
    with tarfile.open(archive) as tar:
      tar.extractall(target, filter="data")
    for directory, _, files in os.walk(target):
      if any(f.startswith("scene_points") and f.endswith(".tiff") for f in files):
        return directory
  return None


def extract_left_frames(video: str, target_dir: str) -> int:
  """Writes the upper (left) half of every frame of a stacked stereo video as ``{i+1:010d}.png``."""
  os.makedirs(target_dir, exist_ok=True)
  count = 0
  for count, (_, frame) in enumerate(video_lib.frames(video), 1):
    left = frame[: frame.shape[0] // 2]
    image_io.write_image(os.path.join(target_dir, splits.scared_image_name(splits.scared_frame_from_video_index(
        count - 1))), left)
  if count == 0:
    raise ValueError(f"video {video!r} holds no readable frame")
  return count


def prepare_scared(raw: str, out: str, splits_dir: str | None = None, test_keyframes=DEFAULT_SCARED_TEST,
                   val_every: int = 10, skip_bad: bool = False) -> Report:
  """See the module docstring. ``splits_dir`` (with ``{train,val,test}_files.txt``, e.g. AF-SfMLearner's
  ``splits/endovis``) replaces the generated splits; its lines are checked against the extracted frames."""
  with _new_out(out):
    report = Report()
    keyframes = find_scared_keyframes(raw)
    if not keyframes:
      raise FileNotFoundError(f"no dataset_N/keyframe_M folders under {raw!r} (expected raw SCARED)")
    frames, points = {}, {}
    bar = Progress("prepare", len(keyframes), "keyframes")
    with tempfile.TemporaryDirectory() as scratch:
      for done, (dataset, keyframe, path) in enumerate(keyframes):
        seq = splits.scared_sequence_name(dataset, keyframe)
        bar.update(done, seq)
        video = os.path.join(path, "data", "rgb.mp4")
        if not os.path.isfile(video):
          report.skipped.append(f"{path}: no data/rgb.mp4 (keyframe without video)")
          continue
        count = extract_left_frames(video, os.path.join(out, seq, "image_02", "data"))
        frames[seq] = list(range(1, count + 1))
        points[seq] = _scene_points_dir(os.path.join(path, "data"), scratch)
        report.sequences += 1
        report.frames += count
      bar.update(len(keyframes))
      bar.close()
      if splits_dir:
        lines, present = {}, {seq: set(ns) for seq, ns in frames.items()}
        for name in ("train", "val", "test"):
          source = os.path.join(splits_dir, f"{name}_files.txt")
          if not os.path.isfile(source):
            continue
          rows = []
          for s in splits.read_split(source):
            if s.frame in present.get(s.sequence, ()):
              rows.append((s.sequence, s.frame, s.side))
            else:
              bad_item(report, skip_bad, f"{source}:{s.line}: frame {s.frame} of {s.sequence!r} was not extracted",
                       FileNotFoundError)
          splits.write_split(splits.split_path(out, name), rows)
          lines[name] = rows
          report.split_lines[name] = len(rows)
      else:
        with_gt = {seq: [n for n in frames[seq] if points[seq] and
                         os.path.isfile(os.path.join(points[seq], splits.scared_gt_name(n)))]
                   for seq in frames if seq in test_keyframes}
        lines = _write_trainval_test(out, report, frames, set(test_keyframes), val_every, with_gt)
      depths, kept = [], []
      for seq, n, side in lines.get("test", []):
        path = os.path.join(points[seq], splits.scared_gt_name(n)) if points.get(seq) else ""
        try:
          depths.append(image_io.read_scene_points_z(path))
          kept.append((seq, n, side))
        except (OSError, ValueError) as e:
          bad_item(report, skip_bad, f"test frame {seq} {n}: {e}", type(e))
      if kept:
        splits.write_split(splits.split_path(out, "test"), kept)
        report.split_lines["test"] = len(kept)
        np.savez_compressed(os.path.join(out, "splits", "gt_depths.npz"), data=np.stack(depths))
    return report


# --- Hamlyn -------------------------------------------------------------------------------------------------
def _hamlyn_sequences(raw: str) -> dict:
  """``rectifiedNN`` name -> folder holding ``image01`` (also one level deeper, ``rectifiedNN/rectifiedNN``)."""
  found = {}
  for directory, subdirs, _ in os.walk(raw):
    name = os.path.basename(directory)
    if re.fullmatch(r"rectified\d+", name) and "image01" in subdirs:
      found[name] = directory
  return found


def _numbered(folder: str, extensions) -> dict:
  """Frame number -> file; numbers from the file stems' digits."""
  files = {}
  for f in sorted(os.listdir(folder)) if os.path.isdir(folder) else []:
    stem, ext = os.path.splitext(f)
    digits = re.findall(r"\d+", stem)
    if ext.lower() in extensions and digits:
      files[int(digits[-1])] = os.path.join(folder, f)
  return files


def read_intrinsics_txt(path: str) -> np.ndarray:
  """Hamlyn ``intrinsics.txt``: a 3x3 (or 3x4) matrix in pixels -> float32 [3, 3]."""
  try:
    values = np.loadtxt(path, dtype=np.float64, ndmin=2)
  except (OSError, ValueError) as e:
    raise ValueError(f"intrinsics file {path!r} cannot be read as a 3x3 matrix: {e}") from e
  if values.shape[0] < 3 or values.shape[1] < 3:
    raise ValueError(f"intrinsics file {path!r}: expected a 3x3 pixel matrix, got shape {values.shape}")
  return values[:3, :3].astype(np.float32)


def prepare_hamlyn(raw: str, out: str, test_sequences=None, skip_bad: bool = False) -> Report:
  """See the module docstring. ``test_sequences`` (default: all) get ``test_files.txt`` with every frame that
  has depth (EndoDAC evaluates on all of them); the others get train/val lines (frames with both neighbours)."""
  with _new_out(out):
    report = Report()
    sequences = _hamlyn_sequences(raw)
    if not sequences:
      raise FileNotFoundError(f"no rectifiedNN/image01 folders under {raw!r} (expected rectified Hamlyn)")
    frames, with_depth = {}, {}
    bar = Progress("prepare", len(sequences), "sequences")
    for done, (seq, folder) in enumerate(sorted(sequences.items())):
      bar.update(done, seq)
      images = _numbered(os.path.join(folder, "image01"), (".jpg", ".jpeg", ".png"))
      if not images:
        bad_item(report, skip_bad, f"{folder}/image01 holds no frames", FileNotFoundError)
        continue
      right = _numbered(os.path.join(folder, "image02"), (".jpg", ".jpeg", ".png"))
      depths = _numbered(os.path.join(folder, "depth01"), (".png",))
      first = image_io.read_rgb(next(iter(images.values())))
      k_px = read_intrinsics_txt(os.path.join(folder, "intrinsics.txt"))
      image_io.write_intrinsics_json(os.path.join(out, seq, "intrinsics.json"),
                                     intrinsics.pixels_to_normalised(k_px, *first.shape[:2]), *first.shape[:2])
      for kind, files, ext in (("image01", images, ".jpg"), ("image02", right, ".jpg"), ("depth01", depths, ".png")):
        for n, path in files.items():
          target = os.path.join(out, seq, kind, splits.hamlyn_frame_name(n) + ext)
          if path.lower().endswith(ext) or (ext == ".jpg" and path.lower().endswith(".jpeg")):
            _link_or_copy(path, target)
          else:
            image_io.write_rgb(target, image_io.read_rgb(path))
      frames[seq], with_depth[seq] = sorted(images), sorted(set(images) & set(depths))
      report.sequences += 1
      report.frames += len(images)
    bar.update(len(sequences))
    bar.close()
    tests = set(frames) if test_sequences is None else set(test_sequences)
    lines = {"train": [], "val": [], "test": []}
    for seq in sorted(frames):
      if seq in tests:
        lines["test"] += [(seq, n, "l") for n in with_depth[seq]]
      if seq not in tests or test_sequences is None:
        lines["train"] += [(seq, n, "l") for n in splits.frames_with_neighbours(frames[seq], (-1, 1))]
    for name, rows in lines.items():
      if rows:
        splits.write_split(splits.split_path(out, name), rows)
        report.split_lines[name] = len(rows)
    return report
