"""The built-in synthetic endoscope: a physically grounded renderer with exact ground truth.

Public API:
  render_dataset(out_dir, preset="laparoscopy", seed=0, overwrite=False, progress=None, reuse=True,
                 split_margin=1, **overrides) -> Path
  render_frame(scene, pose, height, width, rng=None, spot_model="power") -> dict of numpy maps
  sample_sequence(preset, seed, index) -> (Scene, poses [N, 4, 4]);  get_preset(name, **overrides);  PRESETS

On disk (``DIR``):
  manifest.json                      preset, seed, request, version, every parameter, per-sequence scene
                                     parameters, brightness quartiles, sha256 of every file
  splits/{train,val,test}_files.txt  "seq_000<TAB>17<TAB>l" for frames with split_margin neighbours each side,
                                     split by sequence
  seq_000/intrinsics.json            fx, fy, cx, cy normalised (row 0 / W, row 1 / H), width, height, "pinhole"
  seq_000/rgb/000017.png             uint8 RGB (BGR on disk, cv2)
  seq_000/depth/000017.npy           float32 z-depth, mm, 0 = invalid
  seq_000/depth_png/000017.png       uint16 round(256 mm), 0 = invalid (or beyond 255.99 mm)
  seq_000/maps/000017.npz            valid bool; normals, albedo f16 [H,W,3]; shading, specular, illumination f16
  seq_000/poses.npy                  float64 [N, 4, 4] camera-to-world (x right, y down, z forward)
  seq_000/lights.json                per-frame light parameters

Physics: see geometry.py (surfaces, ray casting), lighting.py (light model), camera.py (K, sensor response).
"""
from delightmono_jax.data.synthetic.presets import PRESETS, Preset, get_preset
from delightmono_jax.data.synthetic.render import Scene, render_frame
from delightmono_jax.data.synthetic.sequence import sample_sequence
from delightmono_jax.data.synthetic.writer import render_dataset

__all__ = ["PRESETS", "Preset", "Scene", "get_preset", "render_dataset", "render_frame", "sample_sequence"]
