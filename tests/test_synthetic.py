"""The synthetic endoscope: analytic light transport, saved maps that compose the image, reproducibility."""
import json

import numpy as np
import pytest

from delightmono_jax.data import synthetic
from delightmono_jax.data.synthetic import camera, geometry, lighting, noise, render, texture, writer

H, W = 64, 80


def flat_texture(colour):
  """A texture whose albedo is ``colour`` everywhere (all banks silent)."""
  silent = noise.FourierBank(np.zeros((1, 3), np.float32), np.zeros(1, np.float32), np.zeros(1, np.float32))
  c = np.asarray(colour, np.float32)
  return texture.Texture(np.stack([c, c]), c, c, silent, silent, silent, silent, silent, np.float32(1),
                         np.float32(1), np.float32(0.5))


def make_light(offset=(3.0, -2.0, 0.0), direction=(0.0, 0.0, 1.0), mu=0.0, specular=0.0):
  d = np.asarray(direction, np.float64)
  return lighting.Light(np.asarray(offset, np.float32), (d / np.linalg.norm(d)).astype(np.float32), np.float32(mu),
                        np.float32(0.8), np.float32(40.0), np.float32(specular), np.float32(30.0))


def make_sensor(gain=1.0, vignetting_power=0.0):
  return camera.Sensor(*(np.float32(v) for v in (gain, 2.2, vignetting_power, 0.0, 0.0, 2.0)))


def plane_scene(base, tilt=(0.0, 0.0), light=None, albedo=(0.6, 0.3, 0.2), gain=1.0):
  return render.Scene(geometry.plane(base, tilt), flat_texture(albedo), light or make_light(), make_sensor(gain),
                      camera.normalised_intrinsics(0.6, H, W))


def pixel_rays_np(scene):
  k = camera.pixel_intrinsics(scene.intrinsics, H, W)
  v, u = np.mgrid[0:H, 0:W].astype(np.float64)
  return np.stack([(u - k[0, 2]) / k[0, 0], (v - k[1, 2]) / k[1, 1], np.ones_like(u)], -1)


def expected_shading(points, normal, light, spot=None):
  """Independent float64 reference: I * (d_ref / d)^2 * cos(normal, to light) * spot."""
  to_light = np.asarray(light.offset, np.float64) - points
  d = np.linalg.norm(to_light, axis=-1)
  cosine = np.sum(normal * to_light, -1) / d
  spot = 1.0 if spot is None else spot
  return float(light.intensity) * (float(light.reference_distance) / d) ** 2 * np.maximum(cosine, 0) * spot


@pytest.mark.parametrize("base", [50.0, 110.0])
def test_fronto_parallel_plane_inverse_square(base):
  scene = plane_scene(base)
  out = synthetic.render_frame(scene, np.eye(4), H, W)
  assert out["valid"].all()
  np.testing.assert_allclose(out["depth"], base, rtol=1e-5)
  np.testing.assert_allclose(out["normals"], np.broadcast_to([0, 0, -1], (H, W, 3)), atol=1e-6)
  points = pixel_rays_np(scene) * base
  np.testing.assert_allclose(out["shading"], expected_shading(points, np.array([0, 0, -1.0]), scene.light),
                             rtol=2e-5)
  np.testing.assert_array_equal(out["specular"], 0)
  # The image in linear space is gain * albedo * shading (no vignetting): decode the float image and the PNG.
  linear = out["image"] ** 2.2
  np.testing.assert_allclose(linear, out["radiance"], rtol=1e-4, atol=1e-7)
  np.testing.assert_allclose(out["radiance"], np.array([0.6, 0.3, 0.2]) * out["shading"][..., None], rtol=1e-6)
  reference = np.round(255 * np.clip(np.array([0.6, 0.3, 0.2]) * out["shading"][..., None], 0, 1) ** (1 / 2.2))
  assert np.abs(out["rgb"].astype(int) - reference).max() <= 1


def test_brightness_ratio_between_two_distances_is_inverse_square_times_cosine():
  near, far = (synthetic.render_frame(plane_scene(z), np.eye(4), H, W) for z in (40.0, 120.0))
  light = make_light()
  for v, u in [(32, 40), (5, 7), (60, 75)]:
    ray = pixel_rays_np(plane_scene(40.0))[v, u]
    p_near, p_far = 40.0 * ray, 120.0 * ray
    d_near, d_far = (np.linalg.norm(p - light.offset) for p in (p_near, p_far))
    cos_near, cos_far = ((p[2] - 0.0) / d for p, d in ((p_near, d_near), (p_far, d_far)))
    expected = (d_far / d_near) ** 2 * cos_near / cos_far
    # The ratio of linear image brightness (any channel), so gain and albedo cancel.
    ratio = (near["image"][v, u] ** 2.2) / (far["image"][v, u] ** 2.2)
    np.testing.assert_allclose(ratio, expected, rtol=1e-4)


@pytest.mark.parametrize("tilt", [(0.4, 0.0), (-0.3, 0.5)])
def test_tilted_plane_lambert_cosine_law(tilt):
  light = make_light(offset=(0.0, 0.0, 0.0))
  scene = plane_scene(70.0, tilt, light)
  out = synthetic.render_frame(scene, np.eye(4), H, W)
  rays = pixel_rays_np(scene)
  depth = 70.0 / (1.0 - rays[..., 0] * tilt[0] - rays[..., 1] * tilt[1])
  np.testing.assert_allclose(out["depth"], depth, rtol=1e-5)
  normal = np.array([tilt[0], tilt[1], -1.0]) / np.linalg.norm([tilt[0], tilt[1], -1.0])
  np.testing.assert_allclose(out["normals"], np.broadcast_to(normal, (H, W, 3)), atol=1e-5)
  points = rays * depth[..., None]
  np.testing.assert_allclose(out["shading"], expected_shading(points, normal, light), rtol=2e-5)
  # Light at the optical centre: shading * d^2 is exactly the cosine between the normal and the ray.
  d = np.linalg.norm(points, axis=-1)
  cosine = -(points @ normal) / d
  np.testing.assert_allclose(out["shading"] * d ** 2 / (0.8 * 40.0 ** 2), cosine, rtol=2e-5)


@pytest.mark.parametrize("model", ["power", "exp"])
def test_spotlight_profile(model):
  direction = np.array([0.2, -0.1, 1.0]) / np.linalg.norm([0.2, -0.1, 1.0])
  light = make_light(direction=direction, mu=2.5)
  scene = plane_scene(60.0, light=light)
  out = synthetic.render_frame(scene, np.eye(4), H, W, spot_model=model)
  points = pixel_rays_np(scene) * 60.0
  w = points - light.offset
  cosine = (w @ direction) / np.linalg.norm(w, axis=-1)
  spot = np.maximum(cosine, 0) ** 2.5 if model == "power" else np.exp(-2.5 * (1 - cosine))
  np.testing.assert_allclose(out["shading"], expected_shading(points, np.array([0, 0, -1.0]), light, spot),
                             rtol=5e-5)


def test_vignetting_and_specular_lobe():
  scene = plane_scene(50.0, light=make_light(offset=(0.0, 0.0, 0.0), specular=1.5))._replace(
      sensor=make_sensor(vignetting_power=2.0))
  out = synthetic.render_frame(scene, np.eye(4), H, W)
  rays = pixel_rays_np(scene)
  points = rays * 50.0
  d = np.linalg.norm(points, axis=-1)
  # Light at the camera: half vector = view direction, n . h = cos of the ray to the axis.
  lobe = (50.0 / d) ** 30.0
  np.testing.assert_allclose(out["specular"], 1.5 * 0.8 * (40.0 / d) ** 2 * lobe, rtol=1e-4, atol=1e-7)
  vignetting = (1 / np.linalg.norm(rays, axis=-1)) ** 2
  expected = np.clip(vignetting[..., None] * out["radiance"], 0, 1) ** (1 / 2.2)
  np.testing.assert_allclose(out["image"], expected, rtol=1e-5, atol=1e-6)


def test_unknown_preset_and_field_are_refused():
  with pytest.raises(ValueError, match="preset"):
    synthetic.get_preset("stomach")
  with pytest.raises(ValueError, match="unknown field"):
    synthetic.get_preset("tiny", brightness=2)


def test_splits_by_sequence():
  assert writer.split_of_sequences(12) == ["train"] * 8 + ["val"] * 2 + ["test"] * 2
  assert writer.split_of_sequences(3) == ["train", "val", "test"]
  assert writer.split_of_sequences(1) == ["train"]


@pytest.fixture(scope="module")
def diffuse_dataset(tmp_path_factory):
  out = tmp_path_factory.mktemp("synthetic") / "tiny"
  synthetic.render_dataset(out, "tiny", seed=3, shot_noise=0.0, read_noise=0.0)
  return out


def test_layout_and_manifest(diffuse_dataset):
  manifest = json.loads((diffuse_dataset / "manifest.json").read_text())
  assert manifest["preset"] == "tiny" and manifest["seed"] == 3 and manifest["splits"] == {
      "train": 1, "val": 1, "test": 1}
  files = sorted(p.relative_to(diffuse_dataset).as_posix() for p in diffuse_dataset.rglob("*") if p.is_file())
  assert sorted(manifest["files"]) == [f for f in files if f != "manifest.json"]
  for split, seq in (("train", "seq_000"), ("val", "seq_001"), ("test", "seq_002")):
    lines = (diffuse_dataset / "splits" / f"{split}_files.txt").read_text().splitlines()
    assert lines == [f"{seq}\t{i}\tl" for i in range(1, 5)]
  k = json.loads((diffuse_dataset / "seq_000" / "intrinsics.json").read_text())
  assert (k["width"], k["height"], k["model"]) == (80, 64, "pinhole")
  assert np.isclose(k["fx"] * 80, k["fy"] * 64)   # square pixels
  lights = json.loads((diffuse_dataset / "seq_000" / "lights.json").read_text())
  assert [entry["frame"] for entry in lights] == list(range(6)) and 0 <= lights[0]["mu"] <= 3
  poses = np.load(diffuse_dataset / "seq_000" / "poses.npy")
  assert poses.shape == (6, 4, 4) and poses.dtype == np.float64
  np.testing.assert_allclose(poses[:, :3, :3] @ np.swapaxes(poses[:, :3, :3], 1, 2), np.tile(np.eye(3), (6, 1, 1)),
                             atol=1e-12)
  np.testing.assert_allclose(np.linalg.det(poses[:, :3, :3]), 1.0, atol=1e-12)


def load_frame(root, seq, frame):
  import cv2
  stem = f"{frame:06d}"
  rgb = cv2.imread(str(root / seq / "rgb" / f"{stem}.png"), cv2.IMREAD_UNCHANGED)[..., ::-1]
  depth = np.load(root / seq / "depth" / f"{stem}.npy")
  depth_png = cv2.imread(str(root / seq / "depth_png" / f"{stem}.png"), cv2.IMREAD_UNCHANGED)
  maps = dict(np.load(root / seq / "maps" / f"{stem}.npz"))
  return rgb, depth, depth_png, maps


def test_saved_image_is_albedo_times_illumination_through_the_response(diffuse_dataset):
  manifest = json.loads((diffuse_dataset / "manifest.json").read_text())
  for record in manifest["sequences"]:
    seq, sensor = record["name"], record["sensor"]
    k = json.loads((diffuse_dataset / seq / "intrinsics.json").read_text())
    for frame in (0, 5):
      rgb, depth, depth_png, maps = load_frame(diffuse_dataset, seq, frame)
      np.testing.assert_allclose(maps["illumination"].astype(np.float32),
                                 maps["shading"].astype(np.float32) + maps["specular"].astype(np.float32),
                                 rtol=2e-3, atol=1e-4)
      v, u = np.mgrid[0:H, 0:W]
      rays = np.stack([(u - k["cx"] * W) / (k["fx"] * W), (v - k["cy"] * H) / (k["fy"] * H), np.ones((H, W))], -1)
      vignetting = (1 / np.linalg.norm(rays, axis=-1)) ** sensor["vignetting_power"]
      linear = sensor["gain"] * vignetting[..., None] * maps["albedo"].astype(np.float64) * maps[
          "illumination"].astype(np.float64)[..., None]
      recomposed = np.round(255 * np.clip(linear, 0, 1) ** (1 / sensor["gamma"]))
      error = np.abs(recomposed - rgb)
      assert error.max() <= 2 and error.mean() < 0.3, (error.max(), error.mean())
      assert rgb.std() > 5      # not a blank image
      assert np.array_equal(depth > 0, maps["valid"])
      in_range = maps["valid"] & (depth < 255.99)
      np.testing.assert_array_equal(depth_png > 0, in_range)
      assert np.abs(depth_png / 256.0 - depth)[in_range].max() <= 1 / 512 + 1e-4


def normals_from_depth(depth, k_px):
  """Unit normals [H-2, W-2, 3] from central differences of the back-projected depth, towards the camera."""
  v, u = np.mgrid[0:depth.shape[0], 0:depth.shape[1]]
  points = np.stack([(u - k_px[0, 2]) / k_px[0, 0], (v - k_px[1, 2]) / k_px[1, 1], np.ones_like(depth)], -1)
  points = points * depth[..., None]
  du = points[1:-1, 2:] - points[1:-1, :-2]
  dv = points[2:, 1:-1] - points[:-2, 1:-1]
  n = np.cross(dv, du)
  n /= np.maximum(np.linalg.norm(n, axis=-1, keepdims=True), 1e-12)
  return np.where(np.sum(n * points[1:-1, 1:-1], -1, keepdims=True) > 0, -n, n)


@pytest.mark.parametrize("preset", ["tiny", pytest.param("colon", marks=pytest.mark.slow)])
def test_normals_agree_with_depth_gradients(preset):
  config = synthetic.get_preset(preset, height=H, width=W, frames=2)
  scene, poses = synthetic.sample_sequence(config, 1, 0)
  out = synthetic.render_frame(scene, poses[1], H, W, spot_model=config.spot_model)
  k_px = camera.pixel_intrinsics(scene.intrinsics, H, W)
  estimate = normals_from_depth(out["depth"].astype(np.float64), k_px)
  saved = out["normals"][1:-1, 1:-1]
  d = out["depth"].astype(np.float64)
  # Away from occlusion edges (depth kinks), where central differences straddle two surfaces.
  smooth = ((np.abs(d[2:, 1:-1] + d[:-2, 1:-1] - 2 * d[1:-1, 1:-1]) < 0.02 * d[1:-1, 1:-1])
            & (np.abs(d[1:-1, 2:] + d[1:-1, :-2] - 2 * d[1:-1, 1:-1]) < 0.02 * d[1:-1, 1:-1]))
  valid = smooth & out["valid"][1:-1, 1:-1] & out["valid"][2:, 1:-1] & out["valid"][:-2, 1:-1] & out["valid"][
      1:-1, 2:] & out["valid"][1:-1, :-2]
  np.testing.assert_allclose(np.linalg.norm(out["normals"][out["valid"]], axis=-1), 1.0, atol=1e-5)
  angle = np.degrees(np.arccos(np.clip(np.sum(estimate * saved, -1), -1, 1)))[valid]
  assert valid.mean() > 0.75
  assert np.median(angle) < 1.0 and np.percentile(angle, 90) < 4.0, (np.median(angle), np.percentile(angle, 90))
  # Towards the camera: n . p < 0 for the camera-frame point p.
  rays = np.asarray(camera.pixel_rays(k_px, H, W))
  assert (np.sum(rays * out["normals"], -1)[out["valid"]] < 0).mean() > 0.99


def cavity_h_np(surface, points):
  """Independent float64 h of a height field: base + tilt . xy + sum a sin(w . xy + phi) - z."""
  bank = surface.relief
  xy = points[..., :2].astype(np.float64)
  relief = np.sum(bank.amplitudes * np.sin(xy @ bank.frequencies.T.astype(np.float64) + bank.phases), -1)
  return float(surface.base) + xy @ surface.tilt.astype(np.float64) + relief - points[..., 2]


def test_ray_caster_finds_the_first_crossing_of_the_cavity():
  config = synthetic.get_preset("laparoscopy", height=48, width=60)
  scene, poses = synthetic.sample_sequence(config, 0, 2)
  samples, refinements = render.MARCH[geometry.HeightField]
  k_px = camera.pixel_intrinsics(scene.intrinsics, 48, 60)
  v, u = np.mgrid[0:48, 0:60].astype(np.float64)
  rays = np.stack([(u - k_px[0, 2]) / k_px[0, 0], (v - k_px[1, 2]) / k_px[1, 1], np.ones_like(u)], -1).reshape(-1, 3)
  pose = poses[7].astype(np.float64)
  directions, origin = rays @ pose[:3, :3].T, pose[:3, 3]
  origins = np.broadcast_to(origin, directions.shape).astype(np.float32)
  directions32 = directions.astype(np.float32)   # the reference below keeps float64
  index = np.asarray(geometry.first_crossing(scene.surface, origins, directions32, samples))
  depth, hit = (np.asarray(a) for a in geometry.refine_crossing(scene.surface, origins, directions32, index, samples,
                                                                refinements))
  # The march's depths from the exact bracket, h there in float64: the first sample inside the tissue.
  surface = scene.surface
  slope = directions[:, 2] - directions[:, :2] @ surface.tilt
  level = float(surface.base) + origin[:2] @ surface.tilt - origin[2]
  bound = float(surface.relief_bound) + 1.0
  t0, t1 = np.maximum((level - bound) / slope, 3.0), np.minimum((level + bound) / slope, 300.0)
  ts = t0 + np.linspace(0, 1, samples)[:, None] * (t1 - t0)
  h = cavity_h_np(surface, origin + ts[..., None] * directions)
  inside = h <= 0
  expected = np.where(inside.any(0), np.argmax(inside, 0), samples)
  clear = np.min(np.abs(h), 0) > 1e-3   # rays with no march sample within float32 rounding of the surface
  assert clear.mean() > 0.99 and hit.mean() > 0.95
  np.testing.assert_array_equal(index[clear], expected[clear])
  # The refined hit is a root of the float64 h, inside the bracket the index names.
  points = origin + depth[:, None] * directions
  assert np.percentile(np.abs(cavity_h_np(surface, points[hit])), 99) < 1e-3
  rows = np.arange(len(index))[hit]
  assert np.all(depth[hit] >= ts[index[hit] - 1, rows] - 1e-3) and np.all(depth[hit] <= ts[index[hit], rows] + 1e-3)


def test_same_seed_same_bytes_different_seed_differs(tmp_path):
  small = dict(sequences=1, frames=3)
  a = synthetic.render_dataset(tmp_path / "a", "tiny", seed=5, **small)
  b = synthetic.render_dataset(tmp_path / "b", "tiny", seed=5, **small)
  c = synthetic.render_dataset(tmp_path / "c", "tiny", seed=6, **small)
  files = sorted(p.relative_to(a) for p in a.rglob("*") if p.is_file())
  assert files == sorted(p.relative_to(b) for p in b.rglob("*") if p.is_file())
  for f in files:
    assert (a / f).read_bytes() == (b / f).read_bytes(), f
  assert (a / "seq_000/rgb/000001.png").read_bytes() != (c / "seq_000/rgb/000001.png").read_bytes()
  assert not np.allclose(np.load(a / "seq_000/poses.npy"), np.load(c / "seq_000/poses.npy"))


def test_render_dataset_refuses_a_foreign_non_empty_directory(tmp_path):
  (tmp_path / "notes.txt").write_text("keep me")
  with pytest.raises(FileExistsError, match="not empty"):
    synthetic.render_dataset(tmp_path, "tiny", sequences=1, frames=3)
  synthetic.render_dataset(tmp_path, "tiny", overwrite=True, sequences=1, frames=3)
  assert (tmp_path / "notes.txt").read_text() == "keep me" and (tmp_path / "manifest.json").is_file()


def test_ground_truth_pose_and_depth_warp_the_next_frame_onto_this_one():
  """inverse_warp(albedo_{t+1}, depth_t, inv(pose_{t+1}) @ pose_t, K) reproduces albedo_t where both see it."""
  import jax.numpy as jnp
  from delightmono_jax.ops import geometry as ops_geometry

  # Coarser texture (x8 wavelengths) so that bilinear interpolation of the albedo is accurate at 96x120.
  config = synthetic.get_preset("tiny", height=96, width=120, frames=4, shot_noise=0.0, read_noise=0.0,
                                specular=0.0, texture_scale=8.0)
  scene, poses = synthetic.sample_sequence(config, 2, 0)
  scene = scene._replace(texture=scene.texture._replace(patch_threshold=np.float32(10.0)))   # no flat patches
  h, w = config.height, config.width
  target, source = (synthetic.render_frame(scene, poses[i], h, w) for i in (1, 3))
  k = jnp.asarray(camera.pixel_intrinsics(scene.intrinsics, h, w), jnp.float32)[None]
  depth = jnp.asarray(target["depth"])[None, ..., None]

  def warp(image, transform, depth=depth):
    warped, valid = ops_geometry.inverse_warp(jnp.asarray(image)[None], depth,
                                              jnp.asarray(transform, jnp.float32)[None], k)
    return np.asarray(warped)[0], np.asarray(valid)[0, ..., 0] > 0

  t_to_s = np.linalg.inv(poses[3]) @ poses[1]
  assert np.linalg.norm(t_to_s[:3, 3]) > 1.0     # the camera really moved
  # Visible in both (independent of inverse_warp's own projection): the target point's depth in the source
  # camera matches the source depth map there.
  v, u = np.mgrid[0:h, 0:w]
  k_np = np.asarray(k[0], np.float64)
  points = np.stack([(u - k_np[0, 2]) / k_np[0, 0], (v - k_np[1, 2]) / k_np[1, 1], np.ones((h, w))], -1)
  points = points * target["depth"][..., None]
  z_source = (points @ t_to_s[:3, :3].T + t_to_s[:3, 3])[..., 2]
  source_depth, inside = warp(source["depth"][..., None], t_to_s)
  seen = inside & target["valid"] & (np.abs(source_depth[..., 0] - z_source) < 0.01 * z_source)
  assert seen.mean() > 0.7 and target["albedo"][seen].std() > 0.03

  def error(transform, depth=depth, reduce=np.median):
    return reduce(np.abs(warp(source["albedo"], transform, depth)[0] - target["albedo"])[seen])

  good = error(t_to_s)
  assert good < 1e-3 and error(t_to_s, reduce=np.mean) < 5e-3, (good, error(t_to_s, reduce=np.mean))
  nudged = t_to_s.copy()
  nudged[:3, 3] += [1.0, 0.0, 0.0]
  bad = {"inverted pose": error(np.linalg.inv(t_to_s)), "pose + 1 mm": error(nudged),
         "depth x 2": error(t_to_s, depth * 2.0)}
  assert min(bad.values()) > 5 * good, (good, bad)


def test_cli_refuses_non_empty_out_unless_overwrite(tmp_path, capsys):
  from delightmono_jax import cli
  args = ["synth", "--preset", "tiny", "--out", str(tmp_path), "--sequences", "1", "--frames", "3", "--no-noise",
          "--no-specular"]
  assert cli.main(args) == 0
  manifest = json.loads((tmp_path / "manifest.json").read_text())
  assert manifest["parameters"]["specular"] == 0 and manifest["parameters"]["read_noise"] == 0
  assert "3/3 frames" in capsys.readouterr().err
  assert cli.main(args) == 2
  assert "not empty" in capsys.readouterr().err
  assert cli.main(args + ["--overwrite"]) == 0


def test_split_margin_keeps_the_frames_whose_neighbours_exist_and_is_part_of_the_request(tmp_path):
  out = synthetic.render_dataset(tmp_path / "m", "tiny", sequences=1, frames=8, split_margin=3)
  lines = (out / "splits" / "train_files.txt").read_text().splitlines()
  assert lines == [f"seq_000\t{i}\tl" for i in (3, 4)]   # frames 3 and 4 have +-3 neighbours in 0..7
  assert json.loads((out / "manifest.json").read_text())["request"]["split_margin"] == 3
  with pytest.raises(FileExistsError):   # another margin is another request: the cache is not reused
    synthetic.render_dataset(out, "tiny", sequences=1, frames=8, split_margin=2)
  with pytest.raises(ValueError, match="split_margin"):
    synthetic.render_dataset(tmp_path / "n", "tiny", sequences=1, frames=8, split_margin=4)
