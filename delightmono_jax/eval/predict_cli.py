"""`delightmono predict`: run a checkpoint over a folder of frames or a video.

Writes, per frame NAME, at the model's resolution (cfg.data.height x width), under OUT:
  depth/NAME.npy         float32 [H, W] depth (units: see --scale)
  depth_png/NAME.png     uint16 round(256 * depth), 0 = invalid (export.DEPTH_PNG_SCALE)
  depth_color/NAME.png   colour-mapped disparity (export.colorize_depth: magma, per-frame min..95th percentile)
  reflectance/NAME.png   R as 8-bit RGB;  illumination/NAME.png  the light field L as 8-bit grey
  ply/NAME.ply           with --ply: the point cloud from depth and K (binary; colours from the frame)
  side_by_side.mp4       with --video-out: input | colour depth
  predict.json           what was run (checkpoint, scale source and ratios, K, formats), then the marker COMPLETE.
Everything is written into a temporary sibling folder renamed to OUT at the end, so an interrupted or failed run
never leaves an OUT that looks complete. Decoding runs in a reader thread and writing in a writer thread, both
overlapped with the model call (one jit program: the last batch is padded).
"""
import argparse
import concurrent.futures
import json
import os
import pathlib
import queue
import shutil
import sys
import threading
import time

import cv2
import numpy as np

from delightmono_jax.data import image_io, intrinsics
from delightmono_jax.data.folder import list_frames
from delightmono_jax.eval import depth_eval, export, inference, protocols

_END = object()


def add_arguments(parser: argparse.ArgumentParser) -> None:
  parser.add_argument("--checkpoint", required=True, help="training workdir or checkpoint directory")
  parser.add_argument("--input", required=True, help="folder of frames (png/jpg, one size) or a video file")
  parser.add_argument("--out", required=True, help="output folder (must not exist or be empty)")
  parser.add_argument("--intrinsics", help="intrinsics.json (default: INPUT/intrinsics.json, or beside the video)")
  parser.add_argument("--ply", action="store_true", help="write a point cloud per frame (needs intrinsics)")
  parser.add_argument("--scale", default="none",
                      help="depth units: none (the model's own), median-gt (per frame median(gt)/median(pred), "
                           "needs --gt-depth), fixed=F (multiply by F)")
  parser.add_argument("--gt-depth", help="folder of NAME.npy (float depth, 0 = invalid) or NAME.png (uint16 / 256)")
  parser.add_argument("--video-out", action="store_true", help="also write side_by_side.mp4")
  parser.add_argument("--batch-size", type=int, default=8)
  parser.add_argument("--fps", type=float, default=0.0, help="fps of the mp4 (default: the input video's, or 10)")


def parse_scale(text: str, gt_depth) -> tuple[str, float]:
  """'none' | 'median-gt' | 'fixed=F' -> (mode, factor)."""
  if text == "none":
    return "none", 1.0
  if text == "median-gt":
    if not gt_depth:
      raise ValueError("--scale median-gt needs --gt-depth DIR (ground-truth depth per frame)")
    return "median-gt", 1.0
  if text.startswith("fixed="):
    try:
      factor = float(text[len("fixed="):])
    except ValueError:
      factor = -1.0
    if factor > 0 and np.isfinite(factor):
      return "fixed", factor
  raise ValueError(f"--scale {text!r}: expected none, median-gt or fixed=F with F > 0")


def _intrinsics_path(args) -> pathlib.Path:
  if args.intrinsics:
    return pathlib.Path(args.intrinsics)
  source = pathlib.Path(args.input)
  return (source.parent if source.is_file() else source) / "intrinsics.json"


class FrameSource:
  """Frames of a folder (one size, name order) or a video, as (name, uint8 RGB [h, w, 3])."""

  def __init__(self, path: str):
    self.path = path
    if not os.path.exists(path):
      raise FileNotFoundError(f"--input {path!r} does not exist (expected a folder of frames or a video)")
    self.is_video = os.path.isfile(path)
    if self.is_video:
      capture = cv2.VideoCapture(path)
      if not capture.isOpened():
        raise ValueError(f"--input video {path!r} cannot be opened by OpenCV (unsupported or corrupt file)")
      self.count = int(capture.get(cv2.CAP_PROP_FRAME_COUNT))
      self.fps = capture.get(cv2.CAP_PROP_FPS) or 10.0
      ok, _ = capture.read()
      capture.release()
      if not ok:
        raise ValueError(f"--input video {path!r}: no frame can be decoded")
    else:
      self.files = list_frames(path)
      if not self.files:
        raise ValueError(f"--input folder {path!r} holds no image (png, jpg, bmp, tif)")
      self.count, self.fps = len(self.files), 10.0

  def __iter__(self):
    if self.is_video:
      capture = cv2.VideoCapture(self.path)
      try:
        index = 0
        while True:
          ok, frame = capture.read()
          if not ok:
            return
          yield f"{index:06d}", cv2.cvtColor(frame, cv2.COLOR_BGR2RGB)
          index += 1
      finally:
        capture.release()
    first_shape = None
    for file in self.files:
      image = image_io.read_rgb(file)
      if first_shape is None:
        first_shape = image.shape
      elif image.shape != first_shape:
        raise ValueError(f"--input folder {self.path!r}: {os.path.basename(file)} is {image.shape[1]}x"
                         f"{image.shape[0]} but {os.path.basename(self.files[0])} is {first_shape[1]}x"
                         f"{first_shape[0]}; every frame of a folder must have the same size")
      yield pathlib.Path(file).stem, image


class Progress:
  """A one-line progress bar on stderr."""

  def __init__(self, total: int, stream=sys.stderr):
    self.total, self.done, self.stream, self.start = max(total, 1), 0, stream, time.perf_counter()

  def update(self, n: int) -> None:
    self.done += n
    rate = self.done / max(time.perf_counter() - self.start, 1e-9)
    filled = min(30, 30 * self.done // self.total)
    self.stream.write(f"\rpredict [{'#' * filled}{' ' * (30 - filled)}] {self.done}/{self.total} "
                      f"{rate:.2f} frames/s")
    self.stream.flush()

  def close(self) -> None:
    self.stream.write("\n")


def _read_batches(source, batch_size, height, width, out_queue):
  """Reader thread: (names, originals resized, uint8 [b, H, W, 3]) tuples, then _END (or the exception)."""
  try:
    names, frames = [], []
    for name, image in source:
      names.append(name)
      frames.append(image_io.resize(image, height, width))
      if len(names) == batch_size:
        out_queue.put((names, np.stack(frames)))
        names, frames = [], []
    if names:
      out_queue.put((names, np.stack(frames)))
    out_queue.put(_END)
  except Exception as e:  # handed to the main thread, which raises it
    out_queue.put(e)


def _read_gt(folder, name) -> np.ndarray:
  base = pathlib.Path(folder) / name
  if base.with_suffix(".npy").is_file():
    return np.load(base.with_suffix(".npy")).astype(np.float64)
  if base.with_suffix(".png").is_file():
    return image_io.read_depth_png(str(base.with_suffix(".png")), export.DEPTH_PNG_SCALE).astype(np.float64)
  raise FileNotFoundError(f"--gt-depth {folder!r}: no {name}.npy or {name}.png for frame {name}")


class Writer:
  """Writes one frame's files (runs in the writer thread)."""

  def __init__(self, out: pathlib.Path, args, K, mode, factor):
    self.out, self.args, self.K, self.mode, self.factor = out, args, K, mode, factor
    self.ratios = {}
    for sub in ("depth", "depth_png", "depth_color", "reflectance", "illumination") + (("ply",) if args.ply else ()):
      (out / sub).mkdir(parents=True)
    self.video = None

  def ratio(self, name, disp) -> float:
    if self.mode != "median-gt":
      return self.factor
    gt = _read_gt(self.args.gt_depth, name)
    frames, _ = depth_eval.scale_frames([gt], [disp], protocols.Protocol("median-gt", min_depth=0.0,
                                                                         max_depth=np.inf, clip=False))
    if not frames:
      raise ValueError(f"--gt-depth: the ground truth of frame {name} has no valid (> 0) pixel")
    return frames[0].ratio

  def write(self, names, frames, outputs, fps):
    for i, name in enumerate(names):
      ratio = self.ratio(name, outputs["disp"][i])
      self.ratios[name] = ratio
      depth = outputs["depth"][i, ..., 0] * np.float32(ratio)
      np.save(self.out / "depth" / f"{name}.npy", depth.astype(np.float32))
      export.write_image(self.out / "depth_png" / f"{name}.png", export.depth_png(depth))
      colour = export.colorize_depth(depth)
      export.write_image(self.out / "depth_color" / f"{name}.png", colour)
      export.write_image(self.out / "reflectance" / f"{name}.png", export.to_bgr8(outputs["reflectance"][i]))
      export.write_image(self.out / "illumination" / f"{name}.png", export.to_bgr8(outputs["light"][i]))
      if self.args.ply:
        export.write_ply(self.out / "ply" / f"{name}.ply", export.depth_to_points(depth, self.K), frames[i])
      if self.args.video_out:
        self._video_frame(np.concatenate([frames[i][..., ::-1], colour], axis=1), fps)

  def _video_frame(self, image, fps):
    if self.video is None:
      path = str(self.out / "side_by_side.mp4")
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
    raise ValueError(f"--out {path!r} exists and is not an empty folder; choose a new one")
  out.parent.mkdir(parents=True, exist_ok=True)
  partial = out.parent / f".{out.name}.partial-{os.getpid()}"
  shutil.rmtree(partial, ignore_errors=True)
  partial.mkdir()
  return out, partial


def validate(args):
  """Every check that needs no model: -> (source, scale mode, factor, normalised K or None)."""
  mode, factor = parse_scale(args.scale, args.gt_depth)
  if args.batch_size < 1:
    raise ValueError(f"--batch-size {args.batch_size}: expected >= 1")
  source = FrameSource(args.input)
  k_info = None
  path = _intrinsics_path(args)
  if args.ply or path.is_file():
    if not path.is_file():
      raise FileNotFoundError(f"--ply needs camera intrinsics: {str(path)!r} does not exist; pass --intrinsics FILE "
                              "(JSON: fx, fy, cx, cy normalised by width/height, and width, height)")
    k_info = image_io.read_intrinsics_json(str(path))
  return source, mode, factor, k_info


def predict(args, cfg, predictor: inference.InferenceFn) -> int:
  """The run behind ``run``, with the model given (tests inject one built from ``models.init_variables``)."""
  source, mode, factor, k_info = validate(args)
  height, width = cfg.data.height, cfg.data.width
  K = None
  if k_info is not None:
    k_norm, measured_hw = k_info
    K = intrinsics.resize_intrinsics(intrinsics.normalised_to_pixels(k_norm, *measured_hw), measured_hw,
                                     (height, width))
  out, partial = _prepare_out(args.out)
  fps = args.fps or source.fps
  batches = queue.Queue(maxsize=3)
  reader = threading.Thread(target=_read_batches, args=(source, args.batch_size, height, width, batches),
                            daemon=True)
  writer = None
  progress = Progress(source.count)
  pending = []
  try:
    writer = Writer(partial, args, K, mode, factor)
    reader.start()
    with concurrent.futures.ThreadPoolExecutor(max_workers=1) as pool:
      while (item := batches.get()) is not _END:
        if isinstance(item, Exception):
          raise item
        names, frames = item
        padded = np.concatenate([frames, np.repeat(frames[-1:], args.batch_size - len(names), 0)])
        outputs = {k: v[:len(names)] for k, v in predictor(padded).items()}
        pending.append(pool.submit(writer.write, names, frames, outputs, fps))
        pending[-1].add_done_callback(lambda f, n=len(names): progress.update(n) if not f.exception() else None)
        if len(pending) > 2:          # bounded: at most two batches wait for the writer
          pending.pop(0).result()
      for future in pending:
        future.result()
    writer.close()
    progress.close()
    if not writer.ratios:
      raise ValueError(f"--input {args.input!r}: no frame could be decoded")
    metadata = {
        "checkpoint": args.checkpoint, "input": args.input, "num_frames": len(writer.ratios),
        "resolution": [height, width], "config": cfg.name,
        "scale": {"mode": mode, "factor": factor if mode == "fixed" else None,
                  "ratios": writer.ratios if mode == "median-gt" else None,
                  "units": "gt units" if mode == "median-gt" else
                           ("model units times factor" if mode == "fixed" else "model units (arbitrary scale)")},
        "K_pixels": None if K is None else K.tolist(),
        "depth_png_scale": export.DEPTH_PNG_SCALE, "colormap": "COLORMAP_MAGMA on disparity, min..p95 per frame",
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
  print(f"wrote {len(writer.ratios)} frames to {out}")
  return 0


def run(args) -> int:
  validate(args)       # fail on bad input before spending time on the checkpoint
  cfg, predictor = inference.load_predictor(args.checkpoint)
  return predict(args, cfg, predictor)
