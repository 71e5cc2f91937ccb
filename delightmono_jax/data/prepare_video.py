"""``delightmono prepare video``: a scope's video -> a frame folder that ``FolderDataset`` reads.

``OUT/{k:06d}.png`` (every N-th frame), ``OUT/mask.png`` (the field of view: the user's mask file, or estimated
from the video, see ``fov_mask``), ``OUT/intrinsics.json`` (the calibration given, or one assumed from a field of
view or a focal length, saying so). With ``crop`` the frames, the mask and K are cropped to the mask's bounding
box. The intrinsics describe the frames as written: K follows the crop exactly (``intrinsics.crop_intrinsics``).
"""
import math
import os

import numpy as np

from delightmono_jax.data import fov_mask, image_io, intrinsics
from delightmono_jax.data import video as video_lib
from delightmono_jax.data.folder import IMAGE_EXTENSIONS
from delightmono_jax.data.prepare import Report, bad_item, check_out
from delightmono_jax.progress import Progress

ASSUMED_WARNING = ("the intrinsics are assumed, not calibrated: depth and pose are only relative (no metric scale, "
                   "and shapes and angles carry the error of the assumed focal length)")


def _clear_out(out: str) -> None:
  """Removes what an earlier run wrote (images, intrinsics.json, mask.png; nothing else), so that old frames never
  mix with new ones."""
  for name in sorted(os.listdir(out)) if os.path.isdir(out) else []:
    if name.lower().endswith(IMAGE_EXTENSIONS) or name == "intrinsics.json":
      os.remove(os.path.join(out, name))


def camera_source(intrinsics_file, fov_deg, focal_px) -> str:
  """Checks that exactly one way to the camera is given; -> it, as the user wrote it (``--fov-deg 70``)."""
  given = [name for name, value in (("--intrinsics", intrinsics_file), ("--fov-deg", fov_deg),
                                    ("--focal-px", focal_px)) if value is not None]
  if not given:
    raise ValueError("prepare video needs the camera: --intrinsics FILE (a calibration), or --fov-deg DEG (the "
                     "horizontal field of view across the imaged area) or --focal-px PX to assume one")
  if len(given) > 1:
    raise ValueError(f"prepare video: give one of --intrinsics, --fov-deg, --focal-px (got {', '.join(given)})")
  if fov_deg is not None and not (math.isfinite(fov_deg) and 0 < fov_deg < 180):
    raise ValueError(f"--fov-deg {fov_deg:g}: expected a horizontal field of view between 0 and 180 degrees")
  if focal_px is not None and not (math.isfinite(focal_px) and focal_px > 0):
    raise ValueError(f"--focal-px {focal_px:g}: expected a focal length > 0 in pixels of the video's frames")
  value = {"--intrinsics": intrinsics_file, "--fov-deg": fov_deg, "--focal-px": focal_px}[given[0]]
  return f"{given[0]} {value:g}" if given[0] != "--intrinsics" else f"intrinsics file {intrinsics_file!r}"


def assumed_camera(mask: np.ndarray, fov_deg=None, focal_px=None) -> tuple[np.ndarray, str]:
  """K in pixels of the native frames from a horizontal field of view across the imaged area's width (the mask's
  bounding box) or from a focal length; square pixels, the principal point at the imaged area's centre.
  -> (K, the assumption in words)."""
  x0, y0, x1, y1 = fov_mask.bounding_box(mask)
  if fov_deg is not None:
    focal = (x1 - x0) / 2 / math.tan(math.radians(fov_deg) / 2)
    origin = f"--fov-deg {fov_deg:g} (horizontal, across the imaged area's {x1 - x0} px)"
  else:
    focal, origin = float(focal_px), f"--focal-px {focal_px:g}"
  cx, cy = (x0 + x1 - 1) / 2, (y0 + y1 - 1) / 2
  text = (f"assumed from {origin}: fx = fy = {focal:.1f} px, principal point ({cx:.1f}, {cy:.1f}) = the imaged "
          f"area's centre, at the video's {mask.shape[1]}x{mask.shape[0]}")
  return intrinsics.matrix(focal, focal, cx, cy), text


def _native_camera(intrinsics_file, fov_deg, focal_px, mask, frame_hw, video):
  """-> (K in pixels of the native frames, the assumption in words or None for a calibration)."""
  if intrinsics_file is None:
    return assumed_camera(mask, fov_deg, focal_px)
  k_norm, measured_hw = image_io.read_intrinsics_json(intrinsics_file)
  if not intrinsics.same_aspect(frame_hw, measured_hw):
    raise ValueError(f"video {video!r} has {frame_hw[0]}x{frame_hw[1]} frames, but intrinsics file "
                     f"{intrinsics_file!r} was measured at {measured_hw[0]}x{measured_hw[1]} (another aspect ratio: "
                     "cropped frames need their own intrinsics)")
  return intrinsics.resize_intrinsics(intrinsics.normalised_to_pixels(k_norm, *measured_hw), measured_hw,
                                      frame_hw), None


def _field_of_view(video, mask_file, frame_hw):
  if mask_file:
    return fov_mask.read(mask_file, frame_hw), f"mask file {mask_file}"
  return fov_mask.estimate(fov_mask.video_frames(video), f"video {video!r}"), "estimated from the video"


def prepare_video(video: str, out: str, intrinsics_file: str | None = None, fov_deg: float | None = None,
                  focal_px: float | None = None, every: int = 1, mask_file: str | None = None, crop: bool = False,
                  skip_bad: bool = False, overwrite: bool = False) -> Report:
  """See the module docstring; ``report.notes`` says what was found and assumed."""
  if every < 1:
    raise ValueError(f"--every must be >= 1, got {every}")
  source = camera_source(intrinsics_file, fov_deg, focal_px)
  check_out(out, overwrite, "--overwrite to replace its frames")
  if intrinsics_file is not None:
    image_io.read_intrinsics_json(intrinsics_file)      # a bad file fails before the video is read
  frame_hw = video_lib.probe(video).frame_hw
  mask, mask_origin = _field_of_view(video, mask_file, frame_hw)
  k_native, assumption = _native_camera(intrinsics_file, fov_deg, focal_px, mask, frame_hw, video)
  x0, y0, x1, y1 = fov_mask.bounding_box(mask) if crop else (0, 0, frame_hw[1], frame_hw[0])
  height, width = y1 - y0, x1 - x0
  k_norm = intrinsics.pixels_to_normalised(intrinsics.crop_intrinsics(k_native, x0, y0), height, width)
  problem = intrinsics.plausibility_problem(float(k_norm[0, 0]), float(k_norm[1, 1]), float(k_norm[0, 2]),
                                            float(k_norm[1, 2]), height, width)
  if problem:
    raise ValueError(f"{source} gives an implausible camera for the {width}x{height} frames: {problem}")
  _clear_out(out)
  report = Report(sequences=1)
  os.makedirs(out, exist_ok=True)
  _write_frames(video, out, every, (x0, y0, x1, y1), report, skip_bad)
  fov_mask.write(os.path.join(out, fov_mask.MASK_FILE), mask[y0:y1, x0:x1])
  report.notes.append(f"field of view ({mask_origin}): {fov_mask.describe(mask)}")
  if crop:
    report.notes.append(f"cropped to its bounding box: x {x0}:{x1}, y {y0}:{y1} ({width}x{height}); K's principal "
                        f"point moved by ({-x0}, {-y0}) px")
  extra = {"source": os.path.abspath(video), "every": every, "crop_box": [x0, y0, x1, y1],
           "field_of_view": mask_origin}
  if assumption:
    extra.update(assumed=assumption, warning=ASSUMED_WARNING)
    report.notes += [f"intrinsics: {assumption}", f"warning: {ASSUMED_WARNING}"]
  image_io.write_intrinsics_json(os.path.join(out, "intrinsics.json"), k_norm, height, width, **extra)
  return report


def _write_frames(video, out, every, box, report, skip_bad):
  x0, y0, x1, y1 = box

  def unreadable(index, total):
    bad_item(report, skip_bad, f"video {video!r}: frame {index} of {total} cannot be read")

  bar = Progress("prepare", video_lib.probe(video).count, "frames")
  for index, frame in video_lib.frames(video, on_unreadable=unreadable):
    if index % every == 0:
      image_io.write_image(os.path.join(out, f"{report.frames:06d}.png"), frame[y0:y1, x0:x1])
      report.frames += 1
    bar.update(index + 1, f"{report.frames} written")
  bar.close()
  if report.frames == 0:
    raise ValueError(f"video {video!r} holds no readable frame")
