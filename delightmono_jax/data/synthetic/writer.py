"""Writes a rendered dataset in the project's on-disk layout (docs: delightmono_jax/data/synthetic/__init__.py).

Every file is encoded in memory, hashed (sha256, into the manifest) and written; writing runs in two threads
while the next frame renders. The manifest is written last: its presence marks a complete dataset.
"""
import concurrent.futures
import dataclasses
import hashlib
import io
import json
import pathlib
import shutil
import zipfile

import cv2
import numpy as np

import delightmono_jax
from delightmono_jax.data import image_io
from delightmono_jax.progress import Progress
from delightmono_jax.data.synthetic import camera, geometry, lighting, presets, render, sequence

RENDERER_VERSION = "2"
SPLITS = ("train", "val", "test")


def split_of_sequences(count: int) -> list:
  """Split name per sequence: the last ~1/6 test, the ~1/6 before them val, the rest train (3 -> 1/1/1)."""
  if count < 3:
    return ["train"] * (count - (count == 2)) + ["test"] * (count == 2)
  held = max(1, round(count / 6))
  return ["train"] * (count - 2 * held) + ["val"] * held + ["test"] * held


def savez_bytes(**arrays) -> bytes:
  """np.savez's layout (uncompressed zip of .npy files) with a fixed timestamp, so equal data give equal bytes."""
  buffer = io.BytesIO()
  with zipfile.ZipFile(buffer, "w", compression=zipfile.ZIP_STORED) as archive:
    for name, value in arrays.items():
      entry = io.BytesIO()
      np.lib.format.write_array(entry, np.asanyarray(value), allow_pickle=False)
      archive.writestr(zipfile.ZipInfo(name + ".npy", date_time=(1980, 1, 1, 0, 0, 0)), entry.getvalue())
  return buffer.getvalue()


def _npy_bytes(array) -> bytes:
  buffer = io.BytesIO()
  np.lib.format.write_array(buffer, np.asanyarray(array), allow_pickle=False)
  return buffer.getvalue()


def _png_bytes(image) -> bytes:
  ok, data = cv2.imencode(".png", image)
  if not ok:
    raise RuntimeError("cv2.imencode failed to encode a PNG")
  return data.tobytes()


def _json_bytes(value) -> bytes:
  return (json.dumps(value, indent=1, sort_keys=True) + "\n").encode()


def frame_files(name: str, frame: int, out: dict) -> dict:
  """Relative path -> bytes of one rendered frame (``out`` from render.render_frame)."""
  stem = f"{frame:06d}"
  maps = savez_bytes(valid=out["valid"], normals=out["normals"].astype(np.float16),
                     albedo=out["albedo"].astype(np.float16), shading=out["shading"].astype(np.float16),
                     specular=out["specular"].astype(np.float16),
                     illumination=out["illumination"].astype(np.float16))
  return {f"{name}/rgb/{stem}.png": _png_bytes(out["rgb"][..., ::-1]),
          f"{name}/depth/{stem}.npy": _npy_bytes(out["depth"].astype(np.float32)),
          f"{name}/depth_png/{stem}.png": _png_bytes(image_io.depth_to_png(out["depth"])),
          f"{name}/maps/{stem}.npz": maps}


def _light_record(light: lighting.Light, spot_model: str, frame: int) -> dict:
  record = lighting.to_json(light)
  return {"frame": frame, "spot_model": spot_model, "offset_mm": record.pop("offset"),
          "reference_distance_mm": record.pop("reference_distance"), **record}


def _remove_previous(out_dir: pathlib.Path) -> None:
  for path in [out_dir / "manifest.json", out_dir / "splits", *out_dir.glob("seq_[0-9]*")]:
    if path.is_dir():
      shutil.rmtree(path)
    elif path.exists():
      path.unlink()


def render_dataset(out_dir, preset: str = "laparoscopy", seed: int = 0, overwrite: bool = False,
                   progress=None, reuse: bool = True, split_margin: int = 1, **overrides) -> pathlib.Path:
  """Renders ``preset`` (with ``overrides``, any presets.Preset field) into ``out_dir``; returns its path.

  The split files list the frames that have ``split_margin`` neighbours on each side (1 for frame offsets of
  +-1; a training with ``data.frame_offsets=(0, -3, 3)`` needs 3).

  With ``reuse``, an ``out_dir`` that already holds a complete dataset made with the same request (preset, seed,
  overrides, renderer version) is kept as it is (a cache). Otherwise a non-empty ``out_dir`` is refused
  (FileExistsError) unless ``overwrite``, which removes a previous dataset there (manifest.json, splits/,
  seq_*/). ``progress``: None, True (a line on stderr) or a callable ``(done, total)``.
  """
  out_dir = pathlib.Path(out_dir)
  config = presets.get_preset(preset, **overrides)
  if not 0 <= split_margin < (config.frames + 1) // 2:
    raise ValueError(f"split_margin: expected 0 <= margin < {(config.frames + 1) // 2} for {config.frames} frames "
                     f"per sequence, got {split_margin!r}")
  request = {"preset": preset, "seed": int(seed), "overrides": dict(sorted(overrides.items())),
             "version": RENDERER_VERSION, **({"split_margin": split_margin} if split_margin != 1 else {})}
  manifest_path = out_dir / "manifest.json"
  if reuse and manifest_path.is_file() and not overwrite:
    try:
      if json.loads(manifest_path.read_text()).get("request") == json.loads(json.dumps(request)):
        return out_dir
    except json.JSONDecodeError:
      pass
  if out_dir.exists() and any(out_dir.iterdir()):
    if not overwrite:
      raise FileExistsError(f"out_dir {str(out_dir)!r} is not empty (and holds no dataset of this request); "
                            "pass overwrite=True / --overwrite to replace it")
    _remove_previous(out_dir)
  out_dir.mkdir(parents=True, exist_ok=True)

  splits = split_of_sequences(config.sequences)
  total = config.sequences * config.frames
  done = 0
  bar = Progress("synth", total, "frames", enabled=progress is True)
  hashes, records, lines = {}, [], {name: [] for name in SPLITS}
  brightness = []

  def write(files: dict) -> dict:
    digests = {}
    for relative, data in files.items():
      path = out_dir / relative
      path.parent.mkdir(parents=True, exist_ok=True)
      path.write_bytes(data)
      digests[relative] = hashlib.sha256(data).hexdigest()
    return digests

  with concurrent.futures.ThreadPoolExecutor(max_workers=2) as pool:
    pending = []
    for index in range(config.sequences):
      name = f"seq_{index:03d}"
      scene, poses = sequence.sample_sequence(config, seed, index)
      k = scene.intrinsics
      pending.append(pool.submit(write, {
          f"{name}/intrinsics.json": _json_bytes({"fx": k[0, 0], "fy": k[1, 1], "cx": k[0, 2], "cy": k[1, 2],
                                                   "width": config.width, "height": config.height,
                                                   "model": "pinhole"}),
          f"{name}/poses.npy": _npy_bytes(poses.astype(np.float64)),
          f"{name}/lights.json": _json_bytes([_light_record(scene.light, config.spot_model, f)
                                              for f in range(config.frames)])}))
      for frame in range(config.frames):
        out = render.render_frame(scene, poses[frame], config.height, config.width,
                                  sequence.noise_rng(config, seed, index, frame), config.spot_model)
        brightness.append(out["rgb"].mean(-1)[::4, ::4].ravel())
        pending.append(pool.submit(write, frame_files(name, frame, out)))
        while len(pending) > 8:
          hashes.update(pending.pop(0).result())
        done += 1
        if progress is True:
          bar.update(done, name)
        elif progress:
          progress(done, total)
      lines[splits[index]] += [f"{name}\t{f}\tl" for f in range(split_margin, config.frames - split_margin)]
      records.append({"name": name, "split": splits[index], "frames": config.frames,
                      "surface": geometry.to_json(scene.surface), "texture": geometry.to_json(scene.texture),
                      "light": lighting.to_json(scene.light), "sensor": camera.to_json(scene.sensor),
                      "intrinsics_normalised": np.asarray(k).tolist()})
    for split in SPLITS:
      pending.append(pool.submit(write, {f"splits/{split}_files.txt":
                                         "".join(line + "\n" for line in lines[split]).encode()}))
    for future in pending:
      hashes.update(future.result())
  bar.close()

  quartiles = np.percentile(np.concatenate(brightness), [25, 50, 75]) / 255.0
  manifest = {
      "format": "delightmono-synthetic", "version": RENDERER_VERSION, "package_version": delightmono_jax.__version__,
      "preset": preset, "seed": int(seed), "request": request, "parameters": dataclasses.asdict(config),
      "conventions": {
          "pose": "camera-to-world, right-handed; camera x right, y down, z forward; mm",
          "T_t_to_s": "inv(pose_s) @ pose_t",
          "depth": "z-depth in mm, 0 = invalid; depth_png = round(256 * mm), 0 = invalid or > 255.99 mm",
          "normals": "unit, camera frame, pointing to the camera",
          "radiance": "albedo * illumination, illumination = shading + specular (linear)",
          "camera_response": "s = gain * cos(angle to axis)**vignetting_power * radiance (+ noise: "
                             "sqrt(shot_noise * s + read_noise**2) n); image = clip(s, 0, 1)**(1/gamma), "
                             "0 outside mask_radius half-diagonals; rgb = round(255 * image)",
          "K": "normalised: row 0 / width, row 1 / height; pixel centres at integers"},
      "splits": {split: splits.count(split) for split in SPLITS},
      "stats": {"brightness_quartiles": quartiles.round(4).tolist()},
      "sequences": records, "files": dict(sorted(hashes.items()))}
  manifest_path.write_bytes(_json_bytes(manifest))
  return out_dir
