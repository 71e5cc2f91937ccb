"""Can each network learn alone? The pose net with the ground-truth depth, the depth net with the ground-truth poses.

The training's Monodepth2 terms (``train.loss_terms.compute_terms``: min-reprojection with automask, smoothness) on
a synthetic dataset, with one of the two networks replaced by the renderer's ground truth (translations and depths
in the depth net's units: mm x ``--scale``), the other trained from random weights with Adam (0.9, 0.99), batch
4, no augmentation. Every ``--every`` steps it prints the mean training loss and, for ``--learn depth``, the val
abs_rel of 64 evenly spaced val frames (the synthetic protocol); for ``--learn pose``, the mean relative
translation error and the rotation error in degrees against the ground truth.

  python -m benchmarks.learnability --learn pose|depth --data DIR [--lr 1e-4] [--offset 1] [--steps 600]
                                    [--no-automask] [--height 128 --width 160]
"""
import argparse
import pathlib
import time

import delightmono_jax  # noqa: F401  (XLA flags before JAX initialises)
import jax
import jax.numpy as jnp
import numpy as np
import optax

from delightmono_jax import config as config_lib
from delightmono_jax import models
from delightmono_jax.data import build_dataset
from delightmono_jax.eval import depth_eval, protocols
from delightmono_jax.ops import geometry
from delightmono_jax.train import loss_terms
from delightmono_jax.models.delightmono import pose_pairs


def _sigmoid_disparities(depth, cfg) -> dict:
  """Depth [B, H, W, 1] in the net's units -> the sigmoid disparities the depth head would output, per scale."""
  lo, hi = 1.0 / cfg.model.max_depth, 1.0 / cfg.model.min_depth
  sigmoid = (1.0 / depth - lo) / (hi - lo)
  return {s: jnp.asarray(sigmoid[:, ::2**s, ::2**s], jnp.float32) for s in cfg.model.scales}


def _rotation_degrees(R) -> np.ndarray:
  return np.degrees(np.arccos(np.clip((np.trace(R, axis1=-2, axis2=-1) - 1) / 2, -1, 1)))


class Batches:
  """Random training batches with the ground truth in the net's units."""

  def __init__(self, args):
    offsets = (0, -args.offset, args.offset)
    self.dataset = build_dataset("synthetic", args.data, "train", args.height, args.width, frame_offsets=offsets,
                                 augment=False, ground_truth=True)
    self.scale, self.rng = args.scale, np.random.default_rng(0)

  def __call__(self, size: int = 4) -> dict:
    items = [self.dataset[int(i)] for i in self.rng.integers(0, len(self.dataset), size)]
    images = jnp.asarray(np.stack([it["images"] for it in items]), jnp.float32)
    depth = np.stack([it["depth_gt"] for it in items])[..., None] * self.scale
    median = np.array([np.median(d[d > 0]) for d in depth])[:, None, None, None]
    return {"images": images, "images_aug": images, "K": jnp.asarray(np.stack([it["K"] for it in items])),
            "fov_mask": jnp.ones(images.shape[:1] + images.shape[2:4] + (1,), jnp.uint8),
            "depth": np.where(depth > 0, depth, median),
            "T": geometry.relative_transforms(jnp.asarray(np.stack([it["pose_gt"] for it in items])), self.scale)}


def main(argv=None) -> None:
  parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
  parser.add_argument("--learn", choices=("pose", "depth"), required=True)
  parser.add_argument("--data", required=True, help="a synthetic dataset (delightmono synth)")
  parser.add_argument("--lr", type=float, default=1e-4)
  parser.add_argument("--offset", type=int, default=1, help="source frames at -offset and +offset")
  parser.add_argument("--steps", type=int, default=600)
  parser.add_argument("--every", type=int, default=100)
  parser.add_argument("--no-automask", action="store_true")
  parser.add_argument("--scale", type=float, default=0.01, help="net units per mm")
  parser.add_argument("--height", type=int, default=128)
  parser.add_argument("--width", type=int, default=160)
  args = parser.parse_args(argv)
  offsets = (0, -args.offset, args.offset)
  config_path = pathlib.Path(__file__).resolve().parents[1] / "configs" / "monodepth2_r18.py"
  cfg = config_lib.load_config(str(config_path),
                               [f"data.frame_offsets={offsets}", f"loss.automask={not args.no_automask}"])
  networks = models.build_networks(cfg.model)
  batches = Batches(args)
  first = batches()
  if args.learn == "depth":
    net, net_input = networks.depth, lambda b: b["images"][:, 0]
  else:
    net, net_input = networks.pose, lambda b: pose_pairs(b["images"], offsets)
  variables = net.init(jax.random.PRNGKey(0), net_input(first), train=False)
  params, stats = variables["params"], variables["batch_stats"]
  tx = optax.adam(args.lr, 0.9, 0.99)
  opt_state = tx.init(params)

  def loss_fn(params, stats, batch, rng):
    out, updates = net.apply({"params": params, "batch_stats": stats}, net_input(batch), train=True,
                             mutable=["batch_stats"])
    if args.learn == "depth":
      outputs = {"disps": out, "T": batch["T"]}
    else:
      axisangle, translation = (x.reshape(2, -1, 3) for x in out)
      outputs = {"disps": _sigmoid_disparities(batch["depth"], cfg),
                 "T": jnp.stack([geometry.transformation_from_parameters(axisangle[i], translation[i],
                                                                         invert=offsets[i + 1] < 0)
                                 for i in range(2)])}
    terms = loss_terms.compute_terms(outputs, batch, cfg, rng)
    return loss_terms.weighted_sum(terms, cfg.loss, terms), (updates["batch_stats"], terms["pe_image"],
                                                             outputs["T"])

  @jax.jit
  def step(params, stats, opt_state, batch, rng):
    (_, (stats, pe, T)), grads = jax.value_and_grad(loss_fn, has_aux=True)(params, stats, batch, rng)
    updates, opt_state = tx.update(grads, opt_state, params)
    return optax.apply_updates(params, updates), stats, opt_state, pe, T

  val = build_dataset("synthetic", args.data, "val", args.height, args.width, frame_offsets=(0,), augment=False,
                      ground_truth=True)
  val_items = [val[int(i)] for i in np.linspace(0, len(val) - 1, 64).astype(int)]
  val_images = np.stack([it["images"][0] for it in val_items])
  predict = jax.jit(lambda v, x: networks.depth.apply(v, x, train=False)[0])

  def val_abs_rel() -> float:
    v = {"params": params, "batch_stats": stats}
    disps = np.concatenate([np.asarray(predict(v, val_images[i:i + 16])) for i in range(0, 64, 16)])
    return depth_eval.evaluate_depth([it["depth_gt"] for it in val_items], list(disps),
                                     protocols.get_protocol("synthetic")).metrics["abs_rel"]

  print(f"learning {args.learn} (the other from the ground truth), lr {args.lr:g}, offsets {offsets}, automask "
        f"{not args.no_automask}, {len(batches.dataset)} train samples of {args.data}")
  if args.learn == "depth":
    print(f"step 0: val abs_rel {val_abs_rel():.4f}")
  started, window = time.perf_counter(), []
  for k in range(1, args.steps + 1):
    batch = batches()
    params, stats, opt_state, pe, T = step(params, stats, opt_state, batch, jax.random.PRNGKey(k))
    T, T_gt = np.asarray(T), np.asarray(batch["T"])
    t_error = (np.linalg.norm(T[..., :3, 3] - T_gt[..., :3, 3], axis=-1).mean()
               / np.linalg.norm(T_gt[..., :3, 3], axis=-1).mean())
    r_error = _rotation_degrees(np.swapaxes(T_gt[..., :3, :3], -1, -2) @ T[..., :3, :3]).mean()
    window.append((float(pe), t_error, r_error, _rotation_degrees(T_gt[..., :3, :3]).mean()))
    if k % args.every == 0:
      loss, t_error, r_error, r_true = np.mean(window, axis=0)
      window = []
      measured = (f"val abs_rel {val_abs_rel():.4f}" if args.learn == "depth" else
                  f"translation error {t_error:.3f} (relative), rotation error {r_error:.3f} deg "
                  f"(the true rotations: {r_true:.3f} deg)")
      print(f"step {k}: loss {loss:.4f}, {measured} ({time.perf_counter() - started:.0f} s)", flush=True)


if __name__ == "__main__":
  main()
