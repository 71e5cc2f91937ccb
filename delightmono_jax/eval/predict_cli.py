"""`delightmono predict`: run a checkpoint over a folder of frames or a video.

The network runs at the model's resolution (cfg.data.height x width); its outputs are upsampled bilinearly to the
input's resolution, as Monodepth2's ``test_simple.py`` does (the disparity, then inverted; ``--model-res`` keeps
the model's resolution). Writes, per frame NAME, under OUT:
  depth/NAME.npy         float32 [H, W] depth (units: see --scale), NaN outside the field of view
  depth_png/NAME.png     uint16 round(256 * depth), 0 = invalid (image_io.DEPTH_PNG_SCALE)
  depth_color/NAME.png   colour-mapped disparity (export.colorize_depth), black where invalid
  reflectance/NAME.png   with --outputs reflectance: R as 8-bit RGB, black outside the field of view
  illumination/NAME.png  with --outputs illumination: the light field L as 8-bit grey, black outside it
  ply/NAME.ply           with --outputs ply: the point cloud from depth and K (binary; colours from the frame)
  montage/NAME.png       the input | colour depth | R | L (those computed), side by side (export.montage)
  montage.mp4            with --video-out: the montages as a video
  predict.json           what was run (checkpoint, outputs, resolutions, field of view, scale, K), then COMPLETE.
``--outputs`` says what is computed: depth alone runs the depth net only. The field of view (``--mask``): by
default the ``mask.png`` of a prepared folder (or beside a video), else estimated from the frames (``fov_mask``).
Everything is written into a temporary sibling folder renamed to OUT at the end, so an interrupted or failed run
never leaves an OUT that looks complete. Decoding runs in a reader thread and writing in a writer thread, both
overlapped with the model call (one jit program: the last batch is padded).
"""
import argparse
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
from delightmono_jax.data import video as video_lib
from delightmono_jax.data.folder import frames_fov_mask, list_frames, read_frames
from delightmono_jax.progress import Progress
from delightmono_jax.eval import depth_eval, export, inference, protocols

_END = object()
OUTPUTS = ("depth", "reflectance", "illumination", "ply")
_UNITS = {"none": "model units (arbitrary scale)", "fixed": "model units times factor", "median-gt": "gt units"}


def add_arguments(parser: argparse.ArgumentParser) -> None:
  parser.add_argument("--checkpoint", required=True, help="training workdir or checkpoint directory")
  parser.add_argument("--input", required=True, help="folder of frames (png/jpg, one size) or a video file")
  parser.add_argument("--out", required=True, help="output folder (must not exist or be empty)")
  parser.add_argument("--intrinsics", help="intrinsics.json (default: INPUT/intrinsics.json, or beside the video)")
  parser.add_argument("--outputs", default="depth",
                      help="comma-separated, what to compute and write: depth, reflectance, illumination, ply "
                           "(point clouds, need intrinsics); default depth (the depth net alone)")
  parser.add_argument("--model-res", action="store_true",
                      help="write the maps at the model's resolution instead of the input's")
  parser.add_argument("--mask", default="auto",
                      help="field of view: auto (INPUT/mask.png, or beside a video, else estimated from the frames), "
                           "none (the whole frame), or an image file (white = imaged area, the frames' size)")
  parser.add_argument("--scale", default="none",
                      help="depth units: none (the model's own), median-gt (per frame median(gt)/median(pred), "
                           "needs --gt-depth), fixed=F (multiply by F)")
  parser.add_argument("--gt-depth", help="folder of NAME.npy (float depth, 0 = invalid) or NAME.png (uint16 / 256)")
  parser.add_argument("--video-out", action="store_true", help="also write montage.mp4")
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


def parse_outputs(text: str) -> tuple[str, ...]:
  """'depth,ply' -> the outputs in ``OUTPUTS`` order; ply needs depth."""
  names = [n.strip() for n in text.split(",") if n.strip()]
  unknown = [n for n in names if n not in OUTPUTS]
  if unknown or not names:
    raise ValueError(f"--outputs {text!r}: expected a comma-separated list of {', '.join(OUTPUTS)}")
  if "ply" in names and "depth" not in names:
    raise ValueError(f"--outputs {text!r}: ply is made from the depth; add depth")
  return tuple(n for n in OUTPUTS if n in names)


def model_outputs(outputs) -> tuple[str, ...]:
  """What the model must compute for ``outputs`` (``inference.OUTPUTS`` names)."""
  return tuple(n for n in inference.OUTPUTS if n in outputs)


def _intrinsics_path(args) -> pathlib.Path:
  if args.intrinsics:
    return pathlib.Path(args.intrinsics)
  source = pathlib.Path(args.input)
  return (source.parent if source.is_file() else source) / "intrinsics.json"


class FrameSource:
  """Frames of a folder (one size, name order) or a video, as (name, uint8 RGB [h, w, 3]); ``frame_hw`` is the
  first frame's size."""

  def __init__(self, path: str):
    self.path = path
    if not os.path.exists(path):
      raise FileNotFoundError(f"--input {path!r} does not exist (expected a folder of frames or a video)")
    self.is_video = os.path.isfile(path)
    self.files = []
    if self.is_video:
      info = video_lib.probe(path, "--input video")
      self.count, self.fps, self.frame_hw = info.count, info.fps, info.frame_hw
    else:
      self.files = list_frames(path)
      if not self.files:
        raise ValueError(f"--input folder {path!r} holds no image (png, jpg, bmp, tif)")
      self.count, self.fps = len(self.files), video_lib.DEFAULT_FPS
      self.frame_hw = image_io.read_rgb(self.files[0]).shape[:2]

  def __iter__(self):
    if self.is_video:
      for index, frame in video_lib.frames(self.path, rgb=True, what="--input video"):
        yield f"{index:06d}", frame
      return
    for file, image in zip(self.files, read_frames(self.files, self.files[0])):
      yield pathlib.Path(file).stem, image


def _read_batches(source, batch_size, height, width, out_queue):
  """Reader thread: (names, frames as read, uint8 [b, H, W, 3] resized for the model) tuples, then _END (or the
  exception)."""
  try:
    names, originals = [], []
    for name, image in source:
      names.append(name)
      originals.append(image)
      if len(names) == batch_size:
        out_queue.put((names, originals, np.stack([image_io.resize(f, height, width) for f in originals])))
        names, originals = [], []
    if names:
      out_queue.put((names, originals, np.stack([image_io.resize(f, height, width) for f in originals])))
    out_queue.put(_END)
  except Exception as e:  # handed to the main thread, which raises it
    out_queue.put(e)


@dataclasses.dataclass
class Plan:
  """What a run computes and writes, settled before the model is loaded."""
  source: FrameSource
  outputs: tuple
  scale_mode: str
  scale_factor: float
  k_info: tuple | None          # (normalised K, the (height, width) it was measured at)
  mask: np.ndarray              # bool [h, w] at the input's resolution
  mask_origin: str


def _field_of_view(args, source: FrameSource) -> tuple[np.ndarray, str]:
  if args.mask == "none":
    return np.ones(source.frame_hw, bool), "none (the whole frame)"
  if args.mask != "auto":
    return fov_mask.read(args.mask, source.frame_hw), f"mask file {args.mask}"
  return frames_fov_mask(args.input, source.files)


def validate(args) -> Plan:
  """Every check that needs no model."""
  outputs = parse_outputs(args.outputs)
  mode, factor = parse_scale(args.scale, args.gt_depth)
  if mode == "median-gt" and "depth" not in outputs:
    raise ValueError("--scale median-gt scales the depth: add depth to --outputs")
  if args.batch_size < 1:
    raise ValueError(f"--batch-size {args.batch_size}: expected >= 1")
  source = FrameSource(args.input)
  k_info = None
  path = _intrinsics_path(args)
  if "ply" in outputs or path.is_file():
    if not path.is_file():
      raise FileNotFoundError(f"--outputs ply needs camera intrinsics: {str(path)!r} does not exist; pass "
                              "--intrinsics FILE (JSON: fx, fy, cx, cy normalised by width/height, and width, height)")
    k_info = image_io.read_intrinsics_json(str(path))
    if not intrinsics.same_aspect(source.frame_hw, k_info[1]):
      raise ValueError(f"--input {args.input!r} has {source.frame_hw[0]}x{source.frame_hw[1]} frames, but intrinsics "
                       f"file {str(path)!r} was measured at {k_info[1][0]}x{k_info[1][1]} (another aspect ratio)")
  mask, origin = _field_of_view(args, source)
  return Plan(source, outputs, mode, factor, k_info, mask, origin)


class Writer:
  """Writes one frame's files (runs in the writer thread), at ``out_hw``, invalid outside ``mask``."""

  def __init__(self, out: pathlib.Path, args, plan: Plan, out_hw, K, mask):
    self.out, self.args, self.plan, self.out_hw, self.K, self.mask = out, args, plan, tuple(out_hw), K, mask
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
    gt = image_io.read_depth_file(str(pathlib.Path(self.args.gt_depth) / name)).astype(np.float64)
    gt[~image_io.resize_mask(self.plan.mask, *gt.shape)] = 0.0
    frames, _ = depth_eval.scale_frames([gt], [disp], protocols.Protocol("median-gt", min_depth=0.0,
                                                                         max_depth=np.inf, clip=False))
    if not frames:
      raise ValueError(f"--gt-depth: the ground truth of frame {name} has no valid (> 0) pixel in the field of view")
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
        export.write_image(self.out / "depth_png" / f"{name}.png", image_io.depth_to_png(depth))
        panels.append(export.colorize_depth(depth))
        export.write_image(self.out / "depth_color" / f"{name}.png", panels[-1])
        if "ply" in self.plan.outputs:
          export.write_ply(self.out / "ply" / f"{name}.ply", export.depth_to_points(depth, self.K), frame)
      for output, key in (("reflectance", "reflectance"), ("illumination", "light")):
        if output in self.plan.outputs:
          image = export.to_bgr8(np.where(self.mask[..., None], self._at_output(outputs[key][i]), 0.0))
          export.write_image(self.out / output / f"{name}.png", image)
          panels.append(image if image.ndim == 3 else cv2.cvtColor(image, cv2.COLOR_GRAY2BGR))
      picture = export.montage(panels)
      export.write_image(self.out / "montage" / f"{name}.png", picture)
      if self.args.video_out:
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
    raise ValueError(f"--out {path!r} exists and is not an empty folder; choose a new one")
  out.parent.mkdir(parents=True, exist_ok=True)
  partial = out.parent / f".{out.name}.partial-{os.getpid()}"
  shutil.rmtree(partial, ignore_errors=True)
  partial.mkdir()
  return out, partial


def predict(args, cfg, predictor: inference.InferenceFn, plan: Plan | None = None) -> int:
  """The run behind ``run``, with the model given (tests inject one built from ``models.init_variables``; it may
  compute more than ``--outputs`` asks for) and ``validate``'s plan if it was made already."""
  plan = plan or validate(args)
  source = plan.source
  model_hw = (cfg.data.height, cfg.data.width)
  out_hw = model_hw if args.model_res else source.frame_hw
  mask = image_io.resize_mask(plan.mask, *out_hw)
  K = None
  if plan.k_info is not None:
    k_norm, measured_hw = plan.k_info
    K = intrinsics.resize_intrinsics(intrinsics.normalised_to_pixels(k_norm, *measured_hw), measured_hw, out_hw)
  print(f"predict: {source.count} frame(s) of {args.input} ({source.frame_hw[1]}x{source.frame_hw[0]}), model at "
        f"{model_hw[1]}x{model_hw[0]}, writing {', '.join(plan.outputs)} at {out_hw[1]}x{out_hw[0]}; field of view "
        f"({plan.mask_origin}): {fov_mask.describe(plan.mask)}", file=sys.stderr, flush=True)
  out, partial = _prepare_out(args.out)
  fps = args.fps or source.fps
  batches = queue.Queue(maxsize=3)
  reader = threading.Thread(target=_read_batches, args=(source, args.batch_size, *model_hw, batches), daemon=True)
  writer = None
  progress = Progress("predict", source.count)
  pending, written = [], 0
  try:
    writer = Writer(partial, args, plan, out_hw, K, mask)
    reader.start()
    with concurrent.futures.ThreadPoolExecutor(max_workers=1) as pool:
      while (item := batches.get()) is not _END:
        if isinstance(item, Exception):
          raise item
        names, originals, frames = item
        padded = np.concatenate([frames, np.repeat(frames[-1:], args.batch_size - len(names), 0)])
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
      raise ValueError(f"--input {args.input!r}: no frame could be decoded")
    metadata = {
        "checkpoint": args.checkpoint, "input": args.input, "num_frames": written, "config": cfg.name,
        "outputs": list(plan.outputs), "resolution": list(out_hw), "model_resolution": list(model_hw),
        "input_resolution": list(source.frame_hw),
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
  print(f"wrote {written} frames to {out}")
  return 0


def run(args) -> int:
  plan = validate(args)       # fail on bad input before spending time on the checkpoint
  cfg, predictor = inference.load_predictor(args.checkpoint, model_outputs(plan.outputs))
  return predict(args, cfg, predictor, plan)
