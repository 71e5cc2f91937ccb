"""How much does the photometric loss say about depth? The training loss of the ground-truth depth against a flat wall.

With the renderer's ground-truth poses, the Monodepth2 photometric loss (min-reprojection with automask over the
two sources) is computed for the ground-truth depth and for a flat wall at each frame's median depth. Their gap is
the whole signal a depth net trained by that loss can get from the scene's shape; it is printed per sensor-noise
level and frame offset, for the SSIM + L1 mix of training (0.85) and for each part alone.

  python -m benchmarks.photometric_signal [--sequences 6] [--frames 48] [--offsets 1 3 5]
"""
import argparse
import tempfile

import delightmono_jax  # noqa: F401  (XLA flags before JAX initialises)
import jax
import jax.numpy as jnp
import numpy as np

from delightmono_jax.data import build_dataset
from delightmono_jax.data.synthetic import presets, render_dataset
from delightmono_jax.ops import geometry, losses

NOISE = {"preset's": 1.0, "1/4": 0.25, "1/10": 0.1, "none": 0.0}


@jax.jit
def _loss(images, depth, T, K, ssim_weight):
  """images [B, 3, H, W, 3] (target first), depth [B, H, W, 1], T [2, B, 4, 4] -> the mean training loss."""
  warped = [losses.photometric_error(geometry.inverse_warp(images[:, f], depth, T[f - 1], K)[0], images[:, 0],
                                     ssim_weight) for f in (1, 2)]
  identity = [losses.photometric_error(images[:, f], images[:, 0], ssim_weight) for f in (1, 2)]
  return jnp.mean(jnp.minimum(jnp.concatenate(warped, -1).min(-1), jnp.concatenate(identity, -1).min(-1)))


def signal(root: str, offset: int, height: int, width: int, count: int = 48) -> dict:
  dataset = build_dataset("synthetic", root, "train", height, width, frame_offsets=(0, -offset, offset),
                          augment=False, ground_truth=True)
  items = [dataset[int(i)] for i in np.linspace(0, len(dataset) - 1, count).astype(int)]
  images = jnp.asarray(np.stack([it["images"] for it in items]), jnp.float32)
  K = jnp.asarray(np.stack([it["K"] for it in items]))
  gt = np.stack([it["depth_gt"] for it in items])[..., None]
  poses = np.stack([it["pose_gt"] for it in items])
  T = jnp.asarray(np.stack([np.linalg.inv(poses[:, f]) @ poses[:, 0] for f in (1, 2)]), jnp.float32)
  median = np.array([np.median(g[g > 0]) for g in gt])[:, None, None, None]
  depth = jnp.asarray(np.where(gt > 0, gt, median), jnp.float32)
  flat = jnp.asarray(np.broadcast_to(median, gt.shape), jnp.float32)
  out = {}
  for name, weight in (("training mix", 0.85), ("L1", 0.0), ("SSIM", 1.0)):
    truth, wall = float(_loss(images, depth, T, K, weight)), float(_loss(images, flat, T, K, weight))
    out[name] = (truth, wall, 100 * (wall - truth) / truth)
  return out


def main(argv=None) -> None:
  parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
  parser.add_argument("--sequences", type=int, default=6)
  parser.add_argument("--frames", type=int, default=48)
  parser.add_argument("--height", type=int, default=128)
  parser.add_argument("--width", type=int, default=160)
  parser.add_argument("--offsets", type=int, nargs="+", default=[1, 3, 5])
  args = parser.parse_args(argv)
  preset = presets.get_preset("laparoscopy")
  print(f"laparoscopy preset, {args.sequences} sequences x {args.frames} frames at {args.height}x{args.width}, "
        "48 train samples each; loss of the ground-truth depth | of a flat wall at the median depth | gap")
  print("| sensor noise | offsets | training mix (0.85 SSIM + 0.15 L1) | L1 | SSIM |")
  print("| --- | --- | --- | --- | --- |")
  with tempfile.TemporaryDirectory() as tmp:
    for label, factor in NOISE.items():
      root = render_dataset(f"{tmp}/{factor}", "laparoscopy", seed=0, split_margin=max(args.offsets),
                            sequences=args.sequences, frames=args.frames, height=args.height, width=args.width,
                            shot_noise=preset.shot_noise * factor, read_noise=preset.read_noise * factor)
      for offset in args.offsets:
        result = signal(str(root), offset, args.height, args.width)
        cells = " | ".join(f"{t:.4f} / {w:.4f} / {g:+.1f} %" for t, w, g in result.values())
        print(f"| {label} | ±{offset} | {cells} |", flush=True)


if __name__ == "__main__":
  main()
