import cv2
import numpy as np
import pytest

from delightmono_jax.data import intrinsics


def _blob(height, width, u0, v0, sigma):
  v, u = np.mgrid[0:height, 0:width].astype(np.float64)   # pixel centres at integers
  return np.exp(-((u - u0) ** 2 + (v - v0) ** 2) / (2 * sigma ** 2)).astype(np.float32)


def _centroid(image):
  v, u = np.mgrid[0:image.shape[0], 0:image.shape[1]]
  return (image * u).sum() / image.sum(), (image * v).sum() / image.sum()


@pytest.mark.parametrize("interpolation,size", [(cv2.INTER_AREA, (16, 20)), (cv2.INTER_LINEAR, (128, 160))])
def test_resize_moves_a_point_where_resized_k_projects_it(interpolation, size):
  u0, v0 = 31.3, 22.7
  image = _blob(64, 80, u0, v0, sigma=4.0)
  resized = cv2.resize(image, (size[1], size[0]), interpolation=interpolation)
  k = intrinsics.matrix(50.0, 60.0, u0, v0)          # the principal point sits on the blob
  k2 = intrinsics.resize_intrinsics(k, (64, 80), size)
  u, v = _centroid(resized)
  np.testing.assert_allclose([u, v], [k2[0, 2], k2[1, 2]], atol=0.03)
  np.testing.assert_allclose([k2[0, 0], k2[1, 1]], [50.0 * size[1] / 80, 60.0 * size[0] / 64], rtol=1e-6)
  # Scaling the principal point linearly would miss by 0.5 (s - 1) pixels.
  if size[1] < 80:
    assert abs(u - u0 * size[1] / 80) > 0.3


def test_flipped_image_with_flipped_k_projects_mirrored_point_to_flipped_pixel():
  width, height = 40, 32
  k = intrinsics.matrix(30.0, 33.0, 17.3, 15.1)
  point = np.array([0.21, -0.13, 1.7])
  uvw = k @ point
  u, v = uvw[:2] / uvw[2]
  kf = intrinsics.flip_intrinsics(k, width)
  uvw_f = kf @ (point * [-1.0, 1.0, 1.0])
  np.testing.assert_allclose(uvw_f[:2] / uvw_f[2], [(width - 1) - u, v], atol=1e-5)
  # And on pixels: a marked pixel lands at the mirrored column.
  image = np.zeros((height, width), np.float32)
  image[int(round(v)), int(round(u))] = 1.0
  flipped = image[:, ::-1]
  row, col = np.argwhere(flipped == 1.0)[0]
  assert (row, col) == (int(round(v)), width - 1 - int(round(u)))
  np.testing.assert_allclose(intrinsics.flip_intrinsics(kf, width), k)   # an involution


def test_normalised_round_trip_and_crop():
  k = intrinsics.matrix(0.82, 1.02, 0.5, 0.5)
  px = intrinsics.normalised_to_pixels(k, 256, 320)
  np.testing.assert_allclose(px, [[262.4, 0, 160], [0, 261.12, 128], [0, 0, 1]], rtol=1e-6)
  np.testing.assert_allclose(intrinsics.pixels_to_normalised(px, 256, 320), k, rtol=1e-6)
  np.testing.assert_allclose(intrinsics.crop_intrinsics(px, 10, 4)[:2, 2], [150, 124])
