"""SCI (Ma, Ma, Liu, Fan and Luo, "Toward fast, flexible, and robust low-light image enhancement", CVPR 2022): the
self-calibrated illumination network, as enhancement before the depth net (the paper's Table 1 baseline).

Training runs ``stages`` weight-sharing stages: the illumination estimator maps the stage's input ``v_t`` to an
illumination ``x_t = clip(v_t + sigmoid(...), 1e-4, 1)``, the reflectance is ``r_t = clip(y / x_t, 0, 1)`` for the
image ``y``, and the calibrator turns ``r_t`` into the next input ``v_{t+1} = y + (r_t - sigmoid(...))``. Inference
keeps the estimator alone, one stage: the enhanced image is ``clip(y / x, 0, 1)``. Layer sizes and initialisation
are SCI's (estimator: 3 channels, 1 block; calibrator: 16 channels, 3 blocks; a block's weights shared across its
repeats, as SCI appends one module several times; convolutions N(0, 0.02) with zero bias, batch-norm scales
N(1, 0.02)).
"""
import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np

from delightmono_jax.models.layers import BatchNorm


def _conv(features: int, name: str) -> nn.Conv:
  return nn.Conv(features, (3, 3), padding="SAME", name=name)   # initialised by init_sci


class _ConvBlock(nn.Module):
  """``depth`` times (3x3 conv, batch norm, ReLU)."""
  channels: int
  depth: int
  train: bool

  @nn.compact
  def __call__(self, x):
    for i in range(self.depth):
      x = _conv(self.channels, f"conv{i}")(x)
      x = BatchNorm(use_running_average=not self.train, name=f"bn{i}")(x)
      x = nn.relu(x)
    return x


class IlluminationEstimator(nn.Module):
  """``v`` [B, H, W, 3] in [0, 1] -> the illumination ``clip(v + sigmoid(out(f)), 1e-4, 1)``, ``f`` = in(v) plus
  ``blocks`` residual repeats of one shared block."""
  channels: int = 3
  blocks: int = 1

  @nn.compact
  def __call__(self, v, train: bool = False):
    features = nn.relu(_conv(self.channels, "in_conv")(v))
    block = _ConvBlock(self.channels, 1, train, name="block")
    for _ in range(self.blocks):
      features = features + block(features)
    return jnp.clip(v + nn.sigmoid(_conv(3, "out_conv")(features)), 1e-4, 1.0)


class Calibrator(nn.Module):
  """``r`` [B, H, W, 3] -> ``r - sigmoid(out(f))``, ``f`` = in(r) (conv, BN, ReLU) plus ``blocks`` residual repeats of
  one shared block of two (conv, BN, ReLU)."""
  channels: int = 16
  blocks: int = 3

  @nn.compact
  def __call__(self, r, train: bool = False):
    features = _ConvBlock(self.channels, 1, train, name="in_block")(r)
    block = _ConvBlock(self.channels, 2, train, name="block")
    for _ in range(self.blocks):
      features = features + block(features)
    return r - nn.sigmoid(_conv(3, "out_conv")(features))


class SCI(nn.Module):
  """The training network: ``y`` -> (the stages' inputs ``v_t``, their illuminations ``x_t``), each [S, B, H, W, 3]."""
  stages: int = 3

  def setup(self):
    self.estimator = IlluminationEstimator()
    self.calibrator = Calibrator()

  def __call__(self, y, train: bool = True):
    inputs, illuminations = [], []
    v = y
    for _ in range(self.stages):
      x = self.estimator(v, train)
      inputs.append(v)
      illuminations.append(x)
      v = y + self.calibrator(jnp.clip(y / x, 0.0, 1.0), train)
    return jnp.stack(inputs), jnp.stack(illuminations)


def init_sci(seed: int, height: int, width: int) -> dict:
  """SCI's initial variables (``params`` and ``batch_stats``, with estimator and calibrator subtrees; the same for
  any number of stages, which share them), drawn with numpy's generator of ``seed`` as SCI's ``weights_init``:
  kernels N(0, 0.02), biases 0, batch-norm scales N(1, 0.02); running statistics 0 and 1. (Drawing them in numpy
  spares compiling a random-number program: about 40 s here, on a busy CPU, for this 6k-parameter network.)"""
  shapes = jax.eval_shape(lambda: SCI(stages=1).init(jax.random.key(0), jnp.zeros((1, height, width, 3))))
  rng = np.random.default_rng(seed)

  def draw(path, leaf):
    name = jax.tree_util.keystr(path)
    if name.endswith("['kernel']"):
      value = rng.normal(0.0, 0.02, leaf.shape)
    elif name.endswith("['scale']"):
      value = rng.normal(1.0, 0.02, leaf.shape)
    else:
      value = np.ones(leaf.shape) if name.endswith("['var']") else np.zeros(leaf.shape)
    return jnp.asarray(value, jnp.float32)

  return jax.tree_util.tree_map_with_path(draw, dict(shapes))


def enhance(estimator_variables: dict, images):
  """Inference: ``images`` [B, H, W, 3] in [0, 1] -> ``clip(images / x, 0, 1)`` with the estimator's illumination."""
  x = IlluminationEstimator().apply(estimator_variables, images, train=False)
  return jnp.clip(images / x, 0.0, 1.0)
