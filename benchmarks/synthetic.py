"""Synthetic endoscope: rendering speed and the default dataset's cost.

  python benchmarks/synthetic.py [--frames 30] [--skip-dataset]

Prints frames/s of render_frame (ray cast, albedo, light, sensor with noise, uint8; excluding PNG writing) at
256x320 and 128x160 for the default preset (laparoscopy) and at 256x320 for the colon preset, wall and
process-CPU time (the CPU may be shared), then renders the whole default preset into a temporary directory:
wall time, size on disk, image brightness quartiles.
"""
import argparse
import json
import pathlib
import tempfile
import time

import numpy as np

from delightmono_jax.data import synthetic
from delightmono_jax.data.synthetic import sequence


def frames_per_second(preset: str, height: int, width: int, frames: int) -> tuple:
  config = synthetic.get_preset(preset, height=height, width=width, frames=frames)
  scene, poses = synthetic.sample_sequence(config, 0, 0)
  synthetic.render_frame(scene, poses[0], height, width, sequence.noise_rng(config, 0, 0, 0))   # compile
  wall, cpu = time.perf_counter(), time.process_time()
  for i in range(frames):
    synthetic.render_frame(scene, poses[i], height, width, sequence.noise_rng(config, 0, 0, i))
  return frames / (time.perf_counter() - wall), frames / (time.process_time() - cpu)


def main() -> None:
  parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  parser.add_argument("--frames", type=int, default=30)
  parser.add_argument("--skip-dataset", action="store_true")
  args = parser.parse_args()
  for preset, height, width in (("laparoscopy", 256, 320), ("laparoscopy", 128, 160), ("colon", 256, 320)):
    wall, cpu = frames_per_second(preset, height, width, args.frames)
    print(f"render {preset} {height}x{width}: {wall:.1f} frames/s wall, {cpu:.1f} frames/s per CPU-second")
  if args.skip_dataset:
    return
  with tempfile.TemporaryDirectory() as tmp:
    out = pathlib.Path(tmp) / "laparoscopy"
    start = time.perf_counter()
    synthetic.render_dataset(out, "laparoscopy", progress=False)
    seconds = time.perf_counter() - start
    manifest = json.loads((out / "manifest.json").read_text())
    size = sum(p.stat().st_size for p in out.rglob("*") if p.is_file())
    p = manifest["parameters"]
    print(f"default preset (laparoscopy): {p['sequences']} sequences x {p['frames']} frames at "
          f"{p['height']}x{p['width']}, splits {manifest['splits']}: rendered and written in {seconds:.1f} s, "
          f"{size / 2 ** 20:.0f} MiB on disk")
    quartiles = np.asarray(manifest["stats"]["brightness_quartiles"])
    print(f"image brightness quartiles (mean of RGB, 0-1): {quartiles.round(3).tolist()} "
          f"(x255: {(quartiles * 255).round(1).tolist()})")


if __name__ == "__main__":
  main()
