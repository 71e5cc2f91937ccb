"""The encoders' max pool and batch norm (fwd + bwd, jit) against flax's ``nn.max_pool`` / ``nn.BatchNorm``, the
border padding of the padded convolutions (``xla_cpu.pad_spatial``, fwd + bwd) against ``jnp.pad``, and the train
step's squared gradient norm (``xla_cpu.sum_of_squares``) against ``jnp.sum(x * x)``.

At the shapes of the ResNet-18 encoders at 128x160 (depth net batch 4, pose net batch 8) and of their kernels,
side by side in one process. Run: python -m benchmarks.layers [--repeats 7]
"""
import argparse

import flax.linen as nn
import jax
import jax.numpy as jnp

from benchmarks.common import time_fn
from delightmono_jax.models.layers import BatchNorm
from delightmono_jax.xla_cpu import max_pool_3x3_stride2, pad_spatial, sum_of_squares

SHAPES = ((8, 64, 80, 64), (4, 64, 80, 64), (8, 32, 40, 64), (4, 32, 40, 64), (8, 16, 20, 128), (4, 4, 5, 512))
# (shape, pad, mode): the reflectance net's 9x9 input conv and 3x3 convs, the depth decoder's finest 3x3 conv
PADS = (((4, 128, 160, 4), 4, "edge"), ((4, 128, 160, 64), 1, "edge"), ((4, 128, 160, 16), 1, "reflect"))
KERNELS = ((3, 3, 512, 512), (3, 3, 256, 256), (3, 3, 64, 64), (512,))


def pool_grad(pool):
  return jax.jit(lambda x, g: jax.vjp(pool, x)[1](g)[0])


def norm_grad(module):
  def loss(params, stats, x, g):
    y, _ = module.apply({"params": params, "batch_stats": stats}, x, mutable=["batch_stats"])
    return jnp.sum(y * g)
  return jax.jit(jax.grad(loss, argnums=(0, 2)))


def main():
  parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
  parser.add_argument("--repeats", type=int, default=7)
  args = parser.parse_args()
  flax_pool = lambda x: nn.max_pool(x, (3, 3), strides=(2, 2), padding=((1, 1), (1, 1)))  # noqa: E731
  pools = {"nn.max_pool": pool_grad(flax_pool), "max_pool_3x3_stride2": pool_grad(max_pool_3x3_stride2)}
  norms = {"nn.BatchNorm": nn.BatchNorm(use_running_average=False, momentum=0.9, epsilon=1e-5,
                                        use_fast_variance=False),
           "layers.BatchNorm": BatchNorm(use_running_average=False)}
  grads = {name: norm_grad(module) for name, module in norms.items()}
  print("fwd + bwd, ms (median of", args.repeats, "after a warm-up)")
  for shape in SHAPES:
    x = jax.random.normal(jax.random.PRNGKey(0), shape)
    row = []
    if shape[1] == 64 and shape[2] == 80:
      pooled = jax.eval_shape(flax_pool, x)
      g = jax.random.normal(jax.random.PRNGKey(1), pooled.shape)
      row += [f"{name} {1e3 * time_fn(fn, x, g, repeats=args.repeats):.2f}" for name, fn in pools.items()]
    g = jax.random.normal(jax.random.PRNGKey(2), shape)
    for name, module in norms.items():
      variables = module.init(jax.random.PRNGKey(0), x)
      seconds = time_fn(grads[name], variables["params"], variables["batch_stats"], x, g, repeats=args.repeats)
      row.append(f"{name} {1e3 * seconds:.2f}")
    print(f"  {str(shape):18s} " + ", ".join(row))
  print("border padding, fwd + bwd, ms")
  for shape, pad, mode in PADS:
    x = jax.random.normal(jax.random.PRNGKey(4), shape)
    forms = {"jnp.pad": lambda y: jnp.pad(y, ((0, 0), (pad, pad), (pad, pad), (0, 0)), mode=mode),
             "pad_spatial": lambda y: pad_spatial(y, pad, mode)}
    g = jax.random.normal(jax.random.PRNGKey(5), forms["jnp.pad"](x).shape)
    print(f"  {str(shape):18s} {pad} {mode:7s} " + ", ".join(
        f"{name} {1e3 * time_fn(pool_grad(fn), x, g, repeats=args.repeats):.2f}" for name, fn in forms.items()))
  squares = {"jnp.sum(x * x)": jax.jit(lambda x: jnp.sum(x * x)), "sum_of_squares": jax.jit(sum_of_squares)}
  print("squared norm of a kernel, ms")
  for shape in KERNELS:
    x = jax.random.normal(jax.random.PRNGKey(3), shape)
    print(f"  {str(shape):18s} " + ", ".join(f"{name} {1e3 * time_fn(fn, x, repeats=args.repeats):.3f}"
                                          for name, fn in squares.items()))


if __name__ == "__main__":
  main()
