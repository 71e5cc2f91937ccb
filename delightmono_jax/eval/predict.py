"""Running a model over a folder of frames or a video (``delightmono predict``, users' scripts): plain functions.

The network runs at the model's resolution (cfg.data.height x width); its outputs are upsampled bilinearly to the
input's resolution, as Monodepth2's ``test_simple.py`` does (the disparity, then inverted; ``model_res`` keeps the
model's resolution). Writes, per frame NAME, under OUT:
  depth/NAME.npy         float32 [H, W] depth (units: see ``scale``), NaN outside the field of view
  depth_png/NAME.png     uint16 round(256 * depth), 0 = invalid (image_io.DEPTH_PNG_SCALE)
  depth_color/NAME.png   colour-mapped disparity (export.colorize_depth), black where invalid
  reflectance/NAME.png   with output reflectance: R as 8-bit RGB, black outside the field of view
  illumination/NAME.png  with output illumination: the light field L as 8-bit grey, black outside it
  ply/NAME.ply           with output ply: the point cloud from depth and K (binary; colours from the frame)
  montage/NAME.png       the input | colour depth | R | L (those computed), side by side (export.montage)
  montage.mp4            with ``video_out``: the montages as a video
  predict.json           what was run (checkpoint, outputs, resolutions, field of view, scale, K, the frames
                         skipped as unreadable with ``skip_bad``), then COMPLETE.
``outputs`` says what is computed: depth alone runs the depth net only. The field of view (``mask``): by default
the ``mask.png`` of a prepared folder (or beside a video), else estimated from the frames (``fov_mask``).
:func:`plan` makes every check that needs no model; :func:`predict` runs one. Everything is written into a
temporary sibling folder renamed to OUT at the end, so an interrupted or failed run never leaves an OUT that looks
complete. Decoding runs in a reader thread and writing in a writer thread, both overlapped with the model call
(one jit program: the last batch is padded).
"""
import concurrent.futures
import dataclasses
import os
import pathlib
import queue
import shutil
import sys
import threading

import cv2
import numpy as np

from delightmono_jax.data import fov_mask, image_io, intrinsics
from delightmono_jax.data.folder import frames_fov_mask
from delightmono_jax.data.frame_source import END, FrameSource, read_batches
from delightmono_jax.eval import depth_eval, export, inference, protocols
from delightmono_jax.progress import Progress

OUTPUTS = ("depth", "reflectance", "illumination", "ply")
_UNITS = {"none": "model units (arbitrary scale)", "fixed": "model units times factor", "median-gt": "gt units"}


def parse_scale(text: str, gt_depth=None) -> tuple[str, float]:
  """'none' | 'median-gt' | 'fixed=F' -> (mode, factor)."""
  if text == "none":
    return "none", 1.0
  if text == "median-gt":
    if not gt_depth:
      raise ValueError("scale median-gt needs gt_depth (--gt-depth DIR: ground-truth depth per frame)")
    return "median-gt", 1.0
  if text.startswith("fixed="):
    try:
      factor = float(text[len("fixed="):])
    except ValueError:
      factor = -1.0
    if factor > 0 and np.isfinite(factor):
      return "fixed", factor
  raise ValueError(f"scale {text!r}: expected none, median-gt or fixed=F with F > 0")


def check_outputs(names) -> tuple[str, ...]:
  """The outputs in ``OUTPUTS`` order; ValueError for an unknown one, none, or ply without depth."""
  names = tuple(names)
  unknown = [n for n in names if n not in OUTPUTS]
  if unknown or not names:
    raise ValueError(f"outputs {names}: expected some of {', '.join(OUTPUTS)}")
  if "ply" in names and "depth" not in names:
    raise ValueError(f"outputs {names}: ply is made from the depth; add depth")
  return tuple(n for n in OUTPUTS if n in names)


def model_outputs(outputs) -> tuple[str, ...]:
  """What the model must compute for ``outputs`` (``inference.OUTPUTS`` names)."""
  return tuple(n for n in inference.OUTPUTS if n in outputs)


@dataclasses.dataclass
class Plan:
  """What a run computes and writes, settled before the model is loaded (:func:`plan`)."""
  source: FrameSource
  outputs: tuple
  scale_mode: str
  scale_factor: float
  gt_depth: str | None
  k_info: tuple | None          # (normalised K, the (height, width) it was measured at)
  mask: np.ndarray              # bool [h, w] at the input's resolution
  mask_origin: str
  batch_size: int


def _intrinsics_path(input_path: str, intrinsics_file: str | None) -> pathlib.Path:
  if intrinsics_file:
    return pathlib.Path(intrinsics_file)
  source = pathlib.Path(input_path)
  return (source.parent if source.is_file() else source) / "intrinsics.json"


def _field_of_view(mask: str, input_path: str, source: FrameSource) -> tuple[np.ndarray, str]:
  if mask == "none":
    return np.ones(source.frame_hw, bool), "none (the whole frame)"
  if mask != "auto":
    return fov_mask.read(mask, source.frame_hw), f"mask file {mask}"
  return frames_fov_mask(input_path, source.files, source.skip_bad)


def plan(input_path: str, *, outputs=("depth",), mask: str = "auto", scale: str = "none",
         gt_depth: str | None = None, intrinsics_file: str | None = None, batch_size: int = 8,
         skip_bad: bool = False) -> Plan:
  """Every check that needs no model.

  Args:
    input_path: a folder of frames (png/jpg, one size) or a video file.
    outputs: some of ``OUTPUTS`` (ply: point clouds, needs intrinsics).
    mask: "auto" (INPUT/mask.png, or beside a video, else estimated from the frames), "none" (the whole frame) or
      an image file (white = imaged area, the frames' size).
    scale: depth units: "none" (the model's own), "median-gt" (per frame median(gt)/median(pred), needs
      ``gt_depth``: a folder of NAME.npy, float depth with 0 invalid, or NAME.png, uint16 / 256), "fixed=F".
    intrinsics_file: intrinsics.json (default INPUT/intrinsics.json, or beside the video).
    skip_bad: leave out the frames that cannot be read (listed in predict.json) instead of failing on the first.
  """
  outputs = check_outputs(outputs)
  mode, factor = parse_scale(scale, gt_depth)
  if mode == "median-gt" and "depth" not in outputs:
    raise ValueError("scale median-gt scales the depth: add depth to the outputs")
  if batch_size < 1:
    raise ValueError(f"batch size {batch_size}: expected >= 1")
  source = FrameSource(input_path, skip_bad)
  if mode == "median-gt":
    _check_gt_depth(gt_depth, source)
  k_info = None
  path = _intrinsics_path(input_path, intrinsics_file)
  if "ply" in outputs or path.is_file():
    if not path.is_file():
      raise FileNotFoundError(f"--outputs ply needs camera intrinsics: {str(path)!r} does not exist; pass "
                              "--intrinsics FILE (JSON: fx, fy, cx, cy normalised by width/height, and width, height)")
    k_info = image_io.read_intrinsics_json(str(path))
    if not intrinsics.same_aspect(source.frame_hw, k_info[1]):
      raise ValueError(f"input {input_path!r} has {source.frame_hw[0]}x{source.frame_hw[1]} frames, but intrinsics "
                       f"file {str(path)!r} was measured at {k_info[1][0]}x{k_info[1][1]} (another aspect ratio)")
  fov, origin = _field_of_view(mask, input_path, source)
  return Plan(source, outputs, mode, factor, gt_depth, k_info, fov, origin, batch_size)


def _check_gt_depth(gt_depth: str, source: FrameSource) -> None:
  """Every frame's ground truth NAME.npy or NAME.png must exist before the model is loaded."""
  folder = pathlib.Path(gt_depth)
  if not folder.is_dir():
    raise FileNotFoundError(f"gt_depth {gt_depth!r} is not a folder (expected NAME.npy or NAME.png per frame)")
  missing = [n for n in source.names if not any((folder / f"{n}{ext}").is_file() for ext in (".npy", ".png"))]
  if missing:
    raise FileNotFoundError(f"gt_depth {gt_depth!r}: no {missing[0]}.npy or {missing[0]}.png, the ground truth of "
                            f"frame {missing[0]} ({len(missing)} of the input's {source.count} frames have none)")


class Writer:
  """Writes one frame's files (runs in the writer thread), at ``out_hw``, invalid outside ``mask``."""

  def __init__(self, out: pathlib.Path, plan: Plan, out_hw, K, mask, video_out: bool):
    self.out, self.plan, self.out_hw, self.K, self.mask = out, plan, tuple(out_hw), K, mask
    self.video_out = video_out
    self.ratios = {}
    folders = {"depth": ("depth", "depth_png", "depth_color"), "reflectance": ("reflectance",),
               "illumination": ("illumination",), "ply": ("ply",)}
    for name in plan.outputs:
      for sub in folders[name]:
        (out / sub).mkdir(parents=True)
    (out / "montage").mkdir()
    self.video = None

  def ratio(self, name, disp) -> float:
    if self.plan.scale_mode != "median-gt":
      return self.plan.scale_factor
    gt = image_io.read_depth_file(str(pathlib.Path(self.plan.gt_depth) / name)).astype(np.float64)
    gt[~image_io.resize_mask(self.plan.mask, *gt.shape)] = 0.0
    frames, _ = depth_eval.scale_frames([gt], [disp], protocols.Protocol("median-gt", min_depth=0.0,
                                                                         max_depth=np.inf, clip=False))
    if not frames:
      raise ValueError(f"gt_depth: the ground truth of frame {name} has no valid (> 0) pixel in the field of view")
    return frames[0].ratio

  def _at_output(self, x) -> np.ndarray:
    return image_io.resize_bilinear(x, *self.out_hw)

  def write(self, names, frames, outputs, fps):
    for i, name in enumerate(names):
      frame = frames[i] if frames[i].shape[:2] == self.out_hw else image_io.resize(frames[i], *self.out_hw)
      panels = [np.ascontiguousarray(frame[..., ::-1])]
      if "depth" in self.plan.outputs:
        ratio = self.ratio(name, outputs["disp"][i])
        self.ratios[name] = ratio
        depth = np.where(self.mask, np.float32(ratio) / self._at_output(outputs["disp"][i])[..., 0], np.nan)
        depth = depth.astype(np.float32)
        np.save(self.out / "depth" / f"{name}.npy", depth)
        image_io.write_image(self.out / "depth_png" / f"{name}.png", image_io.depth_to_png(depth))
        panels.append(export.colorize_depth(depth))
        image_io.write_image(self.out / "depth_color" / f"{name}.png", panels[-1])
        if "ply" in self.plan.outputs:
          export.write_ply(self.out / "ply" / f"{name}.ply", export.depth_to_points(depth, self.K), frame)
      for output, key in (("reflectance", "reflectance"), ("illumination", "light")):
        if output in self.plan.outputs:
          image = export.to_bgr8(np.where(self.mask[..., None], self._at_output(outputs[key][i]), 0.0))
          image_io.write_image(self.out / output / f"{name}.png", image)
          panels.append(image if image.ndim == 3 else cv2.cvtColor(image, cv2.COLOR_GRAY2BGR))
      picture = export.montage(panels)
      image_io.write_image(self.out / "montage" / f"{name}.png", picture)
      if self.video_out:
        self._video_frame(picture, fps)

  def _video_frame(self, image, fps):
    if self.video is None:
      path = str(self.out / "montage.mp4")
      self.video = cv2.VideoWriter(path, cv2.VideoWriter_fourcc(*"mp4v"), fps, (image.shape[1], image.shape[0]))
      if not self.video.isOpened():
        raise ValueError(f"cannot open {path} for writing (OpenCV mp4v)")
    self.video.write(np.ascontiguousarray(image))

  def close(self):
    if self.video is not None:
      self.video.release()


def _prepare_out(path: str) -> tuple[pathlib.Path, pathlib.Path]:
  out = pathlib.Path(path)
  if out.exists() and (not out.is_dir() or any(out.iterdir())):
    raise ValueError(f"out {path!r} exists and is not an empty folder; choose a new one")
  out.parent.mkdir(parents=True, exist_ok=True)
  partial = out.parent / f".{out.name}.partial-{os.getpid()}"
  shutil.rmtree(partial, ignore_errors=True)
  partial.mkdir()
  return out, partial


def predict(cfg, predictor: inference.InferenceFn, plan: Plan, out: str, *, model_res: bool = False,
            video_out: bool = False, fps: float = 0.0, checkpoint: str | None = None, log=None) -> dict:
  """Runs ``predictor`` (``inference.make_predictor``'s, for ``cfg``; it may compute more than ``plan.outputs``)
  over ``plan``'s frames and writes them into the new folder ``out`` -> the metadata written as predict.json.

  ``model_res``: the maps at the model's resolution instead of the input's; ``video_out``: also montage.mp4, at
  ``fps`` (0: the input video's, or 10); ``checkpoint``: recorded; ``log``: where the announcement goes (default
  stderr).
  """
  log = log or (lambda text: print(text, file=sys.stderr, flush=True))
  source = plan.source
  model_hw = (cfg.data.height, cfg.data.width)
  out_hw = model_hw if model_res else source.frame_hw
  mask = image_io.resize_mask(plan.mask, *out_hw)
  K = None
  if plan.k_info is not None:
    k_norm, measured_hw = plan.k_info
    K = intrinsics.resize_intrinsics(intrinsics.normalised_to_pixels(k_norm, *measured_hw), measured_hw, out_hw)
  log(f"predict: {source.count} frame(s) of {source.path} ({source.frame_hw[1]}x{source.frame_hw[0]}), model at "
        f"{model_hw[1]}x{model_hw[0]}, writing {', '.join(plan.outputs)} at {out_hw[1]}x{out_hw[0]}; field of view "
        f"({plan.mask_origin}): {fov_mask.describe(plan.mask)}")
  out, partial = _prepare_out(out)
  fps = fps or source.fps
  batches, stop = queue.Queue(maxsize=3), threading.Event()
  reader = threading.Thread(target=read_batches, args=(source, plan.batch_size, *model_hw, batches, stop),
                            name="predict-reader", daemon=True)
  writer = None
  progress = Progress("predict", source.count)
  pending, written = [], 0
  try:
    writer = Writer(partial, plan, out_hw, K, mask, video_out)
    reader.start()
    with concurrent.futures.ThreadPoolExecutor(max_workers=1) as pool:
      while (item := batches.get()) is not END:
        if isinstance(item, Exception):
          raise item
        names, originals, frames = item
        padded = np.concatenate([frames, np.repeat(frames[-1:], plan.batch_size - len(names), 0)])
        outputs = {k: v[:len(names)] for k, v in predictor(padded).items()}
        pending.append(pool.submit(writer.write, names, originals, outputs, fps))
        pending[-1].add_done_callback(lambda f, n=len(names): progress.advance(n) if not f.exception() else None)
        written += len(names)
        if len(pending) > 2:          # bounded: at most two batches wait for the writer
          pending.pop(0).result()
      for future in pending:
        future.result()
    writer.close()
    progress.close()
    if not written:
      raise ValueError(f"input {source.path!r}: no frame could be decoded")
    if source.skipped:
      log(f"predict: skipped {len(source.skipped)} frame(s) that cannot be read (listed in predict.json), the "
          f"first: {source.skipped[0]}")
    metadata = {
        "checkpoint": checkpoint, "input": source.path, "num_frames": written, "config": cfg.name,
        "outputs": list(plan.outputs), "resolution": list(out_hw), "model_resolution": list(model_hw),
        "input_resolution": list(source.frame_hw), "skipped_frames": source.skipped,
        "upsampling": None if out_hw == model_hw else "bilinear (cv2.INTER_LINEAR, half-pixel centres), disparity "
                                                      "upsampled then inverted",
        "field_of_view": {"source": plan.mask_origin, "coverage": float(plan.mask.mean()),
                          "invalid_outside": "NaN in depth/*.npy, 0 in depth_png, black in the images"},
        "scale": {"mode": plan.scale_mode, "factor": plan.scale_factor if plan.scale_mode == "fixed" else None,
                  "ratios": writer.ratios if plan.scale_mode == "median-gt" else None,
                  "units": _UNITS[plan.scale_mode]},
        "K_pixels": None if K is None else K.tolist(),
        "depth_png_scale": image_io.DEPTH_PNG_SCALE,
        "colormap": "COLORMAP_MAGMA on disparity, min..p95 per frame",
    }
    export.write_json(partial / "predict.json", metadata)
    (partial / "COMPLETE").write_text("ok\n")
    if out.exists():
      out.rmdir()
    os.rename(partial, out)
  except BaseException:
    if writer is not None:
      writer.close()
    shutil.rmtree(partial, ignore_errors=True)
    raise
  finally:  # a reader still inside the decoder at interpreter exit aborts the process (OpenCV)
    stop.set()
    if reader.is_alive():
      reader.join()
  return metadata
