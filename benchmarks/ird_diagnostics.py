"""What a trained DeLightMono model does inside: each term's gradient on each network, the learnt light fields, and
the decomposition next to the renderer's ground truth.

On ``--frames`` evenly spaced snippets of a split (no augmentation), with the checkpoint's config and the networks
in training mode (as the step sees them):
- every enabled term's value and the norm of its gradient on each parameter group (the routed gradients the train
  step applies: ``train.step.loss_and_aux``, one compiled ``jax.grad`` run once per term);
- the gradient of each depth-net term on the bias of each scale's sigmoid head (the last conv before the sigmoid,
  ``dispconv_<s>``; the sum of the term's gradient on that scale's logits over the pixels and both depth passes):
  negative, a descent step raises every disparity of that scale (towards 1, the nearest depth), positive lowers it;
  ``L_dg`` in its other form too (``loss.degradation_form``), so that one run shows both;
- the depth net's sigmoid disparity at each scale (running statistics, as evaluation runs it): mean, range, the
  fraction of pixels at exactly 1 in float32 (where the sigmoid's derivative, computed as ``s (1 - s)``, is exactly
  0: no term can move such a pixel) or below 1e-6, and the spread within a frame (std / mean, averaged over the
  frames; 0 is a constant depth); with ``L_dg``, the fraction of pixels whose clean disparity exceeds the degraded
  frame's, in training mode (each pass normalised by its own batch's statistics, as ``L_dg`` sees them; here the
  batch is the ``--frames`` snippets, not the training batch size) and with the running statistics;
- the light field's theta and centre (mean and spread over the frames), and the Pearson correlation of L, of
  L * A and of R with the ground-truth illumination and albedo (grey, valid pixels);
- ``--out PNG``: one row per frame: input | R | L | attenuation A | R L A | the degraded input | gt albedo |
  gt illumination (each map scaled to its own 99th percentile).

  python -m benchmarks.ird_diagnostics --checkpoint WORKDIR --data DIR [--split test] [--frames 8] [--out FILE.png]
"""
import argparse
import dataclasses
import re

import delightmono_jax  # noqa: F401  (XLA flags before JAX initialises)
import cv2
import jax
import jax.numpy as jnp
import numpy as np
import optax

from delightmono_jax import config as config_lib
from delightmono_jax import models
from delightmono_jax.data import build_dataset
from delightmono_jax.models import delightmono
from delightmono_jax.ops import illumination
from delightmono_jax.ops.metrics import disp_to_depth
from delightmono_jax.train.checkpoint import restore_for_inference
from delightmono_jax.train.loop import train_keys
from delightmono_jax.ops.masks import field_of_view
from delightmono_jax.train.step import loss_and_aux, model_outputs


def _pearson(a, b, mask) -> float:
  a, b = np.asarray(a, np.float64)[mask], np.asarray(b, np.float64)[mask]
  return float(np.corrcoef(a, b)[0, 1]) if a.std() > 0 and b.std() > 0 else float("nan")


def clean_above_degraded(outputs: dict) -> dict:
  """Per scale, the fraction of pixels where ``L_dg``'s target (the clean disparity; with joint statistics the
  shared pass's clean half) exceeds the degraded frame's disparity."""
  target = outputs.get("disps_dg_clean", outputs["disps"])
  return {s: float(np.mean(np.asarray(target[s]) > np.asarray(d))) for s, d in outputs["disps_degraded"].items()}


def disparity_scales(disps: dict) -> dict:
  """``{scale: sigmoid disparity [B, h, w, 1]}`` -> ``{scale: {mean, min, max, at_one, below_1e-6, spread}}``:
  the fractions of pixels at exactly 1.0 and below 1e-6, and the mean over frames of each frame's std / mean."""
  report = {}
  for scale, disp in sorted(disps.items()):
    disp = np.asarray(disp, np.float32).reshape(len(disp), -1)
    spread = disp.std(axis=1, dtype=np.float64) / np.maximum(disp.mean(axis=1, dtype=np.float64), 1e-30)
    report[scale] = {"mean": float(disp.mean()), "min": float(disp.min()), "max": float(disp.max()),
                     "at_one": float(np.mean(disp == 1.0)), "below_1e-6": float(np.mean(disp < 1e-6)),
                     "spread": float(spread.mean())}
  return report


def head_biases(depth_tree, scales) -> list:
  """The bias of each scale's sigmoid head in a depth-group tree (parameters or their gradient): ``dispconv_<s>``
  of the ResNet decoder, ``disp_<s>`` of the tests' tiny net; None for a scale without one (the ViT's DPT heads)."""
  found = {}
  for path, leaf in jax.tree_util.tree_flatten_with_path(depth_tree)[0]:
    keys = [getattr(k, "key", str(k)) for k in path]
    head = [k for k in keys if re.fullmatch(r"(disp|dispconv)_\d+", k)]
    if head and keys[-1] == "bias":
      found[int(head[0].rsplit("_", 1)[1])] = leaf
  return [found.get(s) for s in scales]


def _tile(image) -> np.ndarray:
  image = np.asarray(image, np.float32)
  image = image / max(float(np.percentile(image, 99)), 1e-6)
  image = np.clip(image, 0, 1)
  image = np.repeat(image[..., None], 3, -1) if image.ndim == 2 else (
      np.repeat(image, 3, -1) if image.shape[-1] == 1 else image)
  return np.round(image[..., ::-1] * 255).astype(np.uint8)


def main(argv=None) -> None:
  parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
  parser.add_argument("--checkpoint", required=True)
  parser.add_argument("--data", required=True)
  parser.add_argument("--split", default="test")
  parser.add_argument("--frames", type=int, default=8)
  parser.add_argument("--out", help="PNG of the decomposition panel")
  args = parser.parse_args(argv)
  cfg, variables = restore_for_inference(args.checkpoint)
  diagnose(config_lib.resolve(cfg), variables, args.data, args.split, args.frames, args.out, args.checkpoint)


def diagnose(cfg, variables, data: str, split: str, frames: int, out: str | None, name: str) -> None:
  """Prints the term table, the light field and the correlations of ``variables`` (of ``cfg``'s networks) on
  ``frames`` snippets of a synthetic ``split``; writes the panel to ``out`` if given."""
  networks = models.build_networks(cfg.model)
  dataset = build_dataset("synthetic", data, split, cfg.data.height, cfg.data.width,
                          frame_offsets=tuple(cfg.data.frame_offsets), augment=False, ground_truth=True)
  items = [dataset[int(i)] for i in np.linspace(0, len(dataset) - 1, frames).astype(int)]
  batch = {k: jnp.asarray(np.stack([it[k] for it in items])) for k in train_keys(cfg)}
  params = {g: v["params"] for g, v in variables.items()}
  stats = {g: v["batch_stats"] for g, v in variables.items() if "batch_stats" in v}
  rng = jax.random.PRNGKey(0)
  names = list(jax.eval_shape(lambda p: loss_and_aux(p, stats, batch, rng, networks, cfg)[1][0], params))
  weights = np.array([getattr(cfg.loss, f"w_{n}") for n in names], np.float32)

  scales = tuple(cfg.model.scales)

  def term_gradients(cfg):
    @jax.jit
    def values_and_group_norms(params, stats, batch, selection):
      """The terms, the norm per group of the gradient of ``sum(selection * terms)`` and that gradient on each
      head's bias: one compiled program, run once per term with a one-hot ``selection`` (0 x a finite term
      contributes exact zeros). The batch is an argument, not a closed-over constant, which XLA would spend minutes
      constant-folding."""
      def selected(p):
        values = loss_and_aux(p, stats, batch, rng, networks, cfg)[1][0]
        return jnp.sum(selection * jnp.stack([values[n] for n in names])), values
      grads, values = jax.grad(selected, has_aux=True)(params)
      biases = [jnp.sum(b) if b is not None else jnp.nan for b in head_biases(grads["depth"], scales)]
      return values, jnp.stack([optax.tree.norm(grads[g]) for g in models.GROUPS]), jnp.stack(biases)
    return values_and_group_norms

  print(f"{name}: {frames} snippets of split {split!r}; term values and the norms of their "
        "routed gradients per group (weighted as in the loss)")
  print(f"| term | value | weight | {' | '.join(models.GROUPS)} |")
  print("| --- | --- | --- |" + " --- |" * len(models.GROUPS))
  bias_rows = []
  values_and_group_norms = term_gradients(cfg)
  for i, term in enumerate(names):
    values, norms, biases = values_and_group_norms(params, stats, batch,
                                                   weights * np.eye(len(names), dtype=np.float32)[i])
    print(f"| {term} | {float(values[term]):.5f} | {weights[i]:g} | " + " | ".join(f"{n:.3e}" for n in norms) + " |")
    if norms[models.GROUPS.index("depth")] > 0:
      bias_rows.append((term, biases))
  if "degradation" in names:
    other = "two_sided" if cfg.loss.degradation_form == "one_sided" else "one_sided"
    other_cfg = dataclasses.replace(cfg, loss=dataclasses.replace(cfg.loss, degradation_form=other))
    selection = weights * np.eye(len(names), dtype=np.float32)[names.index("degradation")]
    bias_rows.append((f"degradation ({other})", term_gradients(other_cfg)(params, stats, batch, selection)[2]))
  print("gradient on each sigmoid head's bias (weighted; negative: a descent step raises that scale's disparities "
        "towards 1, the nearest depth)")
  print("| term | " + " | ".join(f"scale {s}" for s in scales) + " |")
  print("| --- |" + " --- |" * len(scales))
  for term, biases in bias_rows:
    print(f"| {term} | " + " | ".join(f"{float(b):+.3e}" for b in biases) + " |")

  needs = delightmono.Needs.for_training(cfg)
  clean, _ = jax.jit(lambda v, images: delightmono.forward(networks, cfg.model, v, images, False,
                                                           delightmono.Needs()))(variables, batch["images"])
  print("depth net's sigmoid disparity per scale (clean frames; at 1: exactly 1.0, zero gradient):")
  for scale, row in disparity_scales(clean["disps"]).items():
    print(f"  scale {scale}: mean {row['mean']:.4g}, range {row['min']:.3g}-{row['max']:.3g}, at 1 "
          f"{100 * row['at_one']:.1f} %, below 1e-6 {100 * row['below_1e-6']:.1f} %, spread in a frame "
          f"{row['spread']:.4f}")
  if not needs.light:
    return
  needs = dataclasses.replace(needs, degradation=delightmono.Degradation.from_loss(cfg.loss))  # L_dg's input, shown
  run = jax.jit(lambda v, images, fov: delightmono.forward(networks, cfg.model, v, images, False, needs, fov=fov))
  outputs, _ = run(variables, batch["images_aug"], field_of_view(batch))
  theta, center = np.asarray(outputs["theta"]), np.asarray(outputs["center"])
  print(f"light field: theta {theta.mean():.3f} +- {theta.std():.3f}, centre x {center[:, 0].mean():.3f} +- "
        f"{center[:, 0].std():.3f}, y {center[:, 1].mean():.3f} +- {center[:, 1].std():.3f}")
  if "degradation" in names:
    trained, _ = jax.jit(lambda v, b: model_outputs(networks, cfg, v, b, True))(variables, batch)
    for mode, passes in (("training mode, as L_dg sees them", trained), ("running statistics", outputs)):
      print(f"clean disparity above the degraded frame's ({mode}), fraction of pixels per scale: " + ", ".join(
          f"scale {s} {fraction:.3f}" for s, fraction in clean_above_degraded(passes).items()))
  depth = disp_to_depth(outputs["disps"][0], cfg.model.min_depth, cfg.model.max_depth)[1]
  attenuation = np.asarray(illumination.attenuation(depth, cfg.loss.beta, cfg.loss.attenuation_sign))
  light = np.asarray(outputs["light"])
  reflectance = np.asarray(outputs["reflectance"][0]) if "reflectance" in outputs else None
  degraded = np.asarray(outputs["degraded"])
  scores = {"L": [], "L*A": [], "R": []}
  rows = []
  for i, item in enumerate(items):
    valid = item["illumination_gt"] > 0
    scores["L"].append(_pearson(light[i, ..., 0], item["illumination_gt"], valid))
    scores["L*A"].append(_pearson(light[i, ..., 0] * attenuation[i, ..., 0], item["illumination_gt"], valid))
    image = np.asarray(item["images"][0], np.float32)
    tiles = [image]
    if reflectance is not None:
      scores["R"].append(_pearson(reflectance[i].mean(-1), item["albedo_gt"].mean(-1), valid))
      tiles += [reflectance[i]]
    tiles += [light[i], attenuation[i]]
    if reflectance is not None:
      tiles += [reflectance[i] * light[i] * attenuation[i]]
    tiles += [degraded[i], item["albedo_gt"], item["illumination_gt"]]
    rows.append(np.concatenate([_tile(t) for t in tiles], axis=1))
  print("Pearson correlation with the ground truth (valid pixels, mean over frames): "
        + ", ".join(f"{k} {np.nanmean(v):.3f}" for k, v in scores.items() if v)
        + " (L and L*A against the illumination map, R against the albedo, grey)")
  if out:
    cv2.imwrite(out, np.concatenate(rows, axis=0))
    print(f"wrote {out}")


if __name__ == "__main__":
  main()
