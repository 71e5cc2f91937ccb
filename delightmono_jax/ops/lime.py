"""LIME (Guo, Li and Ling, "LIME: Low-light image enhancement via illumination map estimation", TIP 2017) with the
paper's sped-up solver; numpy and a sparse direct solve, per image.

1. Initial illumination ``T0(x) = max_c I_c(x)``: no pixel of ``I / T0`` exceeds 1.
2. Refinement (the sped-up form of the paper's problem): ``T = argmin_T ||T - T0||^2 + alpha * sum_x sum_d
   W_d(x) (grad_d T(x))^2 / (|grad_d T0(x)| + eps)`` over the horizontal and vertical forward differences ``d``,
   with the structure-aware weights of the paper's Strategy III, ``W_d(x) = 1 / (|(G_sigma * grad_d T0)(x)| + eps)``
   (a normalised Gaussian window, so the paper's numerator ``sum_y G_sigma(x, y)`` is 1). The minimiser solves one
   sparse linear system, ``(Id + alpha * sum_d D_d^T diag(w_d) D_d) t = t0``.
3. Gamma: ``T <- T ** gamma``; the enhanced image ``I / T`` clipped to [0, 1]. The paper's optional denoising (BM3D
   on the enhanced image) is not applied.
"""
import cv2
import numpy as np
import scipy.sparse
import scipy.sparse.linalg


def initial_illumination(image: np.ndarray) -> np.ndarray:
  """float RGB [H, W, 3] in [0, 1] -> ``T0`` [H, W], the brightest channel of each pixel."""
  return np.max(image, axis=-1)


def _differences(height: int, width: int) -> tuple[scipy.sparse.csr_matrix, scipy.sparse.csr_matrix]:
  """Forward differences along x and y over the row-major flattened image (0 at the last column / row)."""
  index = np.arange(height * width)
  has_right = (index % width < width - 1).astype(np.float64)
  has_below = (index < (height - 1) * width).astype(np.float64)
  dx = scipy.sparse.diags([-has_right, has_right[:-1]], [0, 1], format="csr")
  dy = scipy.sparse.diags([-has_below, has_below[:-width]], [0, width], format="csr")
  return dx, dy


def smoothing_weights(t0: np.ndarray, sigma: float, eps: float) -> tuple[np.ndarray, np.ndarray]:
  """The per-pixel weights ``w_d = W_d / (|grad_d T0| + eps)`` of the quadratic problem, for x and y ([H, W] each)."""
  dx, dy = _differences(*t0.shape)
  weights = []
  for d in (dx, dy):
    grad = (d @ t0.ravel().astype(np.float64)).reshape(t0.shape)
    structure = cv2.GaussianBlur(grad, (0, 0), sigmaX=float(sigma), borderType=cv2.BORDER_REFLECT)
    weights.append(1.0 / ((np.abs(structure) + eps) * (np.abs(grad) + eps)))
  return weights[0], weights[1]


def refine_illumination(t0: np.ndarray, alpha: float = 0.15, sigma: float = 2.0, eps: float = 1e-3) -> np.ndarray:
  """``T0`` [H, W] -> the refined illumination ``T`` [H, W] (step 2 of the module docstring)."""
  if alpha < 0 or sigma <= 0 or eps <= 0:
    raise ValueError(f"lime: alpha must be >= 0 and sigma, eps > 0; got {alpha}, {sigma}, {eps}")
  dx, dy = _differences(*t0.shape)
  wx, wy = smoothing_weights(t0, sigma, eps)
  system = (scipy.sparse.identity(t0.size, format="csr")
            + alpha * (dx.T @ scipy.sparse.diags(wx.ravel()) @ dx + dy.T @ scipy.sparse.diags(wy.ravel()) @ dy))
  t = scipy.sparse.linalg.spsolve(system.tocsc(), t0.ravel().astype(np.float64))
  return t.reshape(t0.shape)


def lime(image: np.ndarray, alpha: float = 0.15, gamma: float = 0.8, sigma: float = 2.0,
         eps: float = 1e-3) -> tuple[np.ndarray, np.ndarray]:
  """float RGB [H, W, 3] in [0, 1] -> (the enhanced image [H, W, 3] float32 in [0, 1], the illumination
  ``T ** gamma`` [H, W] it was divided by)."""
  if image.ndim != 3 or image.shape[-1] != 3:
    raise ValueError(f"lime: expected an RGB image [H, W, 3], got shape {image.shape}")
  t = np.clip(refine_illumination(initial_illumination(image), alpha, sigma, eps), eps, 1.0) ** gamma
  return np.clip(image / t[..., None], 0.0, 1.0).astype(np.float32), t.astype(np.float32)
