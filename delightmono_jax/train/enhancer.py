"""Training SCI's illumination network (``models/sci.py``) on a dataset's training frames with SCI's unsupervised
loss (``ops/sci_loss.py``) and SCI's optimiser: Adam (lr 3e-4, betas 0.9/0.999) with an L2 weight decay of 3e-4 added
to the gradients as torch's ``Adam(weight_decay=...)`` does, after clipping the gradients' global norm to 5. The
estimator's variables are what inference keeps (``weights/enhancer_file.py``)."""
import jax
import numpy as np
import optax

from delightmono_jax.models import sci
from delightmono_jax.ops.sci_loss import sci_loss
from delightmono_jax.progress import Progress


def make_step(learning_rate: float, weight_decay: float = 3e-4, clip_norm: float = 5.0):
  """-> (optimiser, jitted ``step(variables, opt_state, images) -> (variables, opt_state, loss)``)."""
  tx = optax.chain(optax.clip_by_global_norm(clip_norm), optax.add_decayed_weights(weight_decay),
                   optax.adam(learning_rate, 0.9, 0.999))
  model = sci.SCI()

  @jax.jit
  def step(variables, opt_state, images):
    def loss_fn(params):
      (inputs, illuminations), updates = model.apply({"params": params, "batch_stats": variables["batch_stats"]},
                                                     images, train=True, mutable=["batch_stats"])
      return sci_loss(inputs, illuminations), updates["batch_stats"]

    (loss, stats), grads = jax.value_and_grad(loss_fn, has_aux=True)(variables["params"])
    updates, opt_state = tx.update(grads, opt_state, variables["params"])
    return {"params": optax.apply_updates(variables["params"], updates), "batch_stats": stats}, opt_state, loss

  return tx, step


def estimator_variables(variables: dict) -> dict:
  """SCI's training variables -> those of the illumination estimator alone (what ``sci.enhance`` takes)."""
  return {collection: variables[collection]["estimator"] for collection in ("params", "batch_stats")}


def train_sci(dataset, *, steps: int, batch_size: int, learning_rate: float = 3e-4, seed: int = 0,
              progress: bool = True) -> tuple[dict, list[float]]:
  """``dataset``: a ``FrameSequenceDataset`` (its target frames are used) -> (the estimator's variables, the loss of
  every step). Each step's batch is drawn uniformly from the dataset's items with ``seed``."""
  if steps < 1 or batch_size < 1:
    raise ValueError(f"train-enhancer: steps and batch size must be >= 1, got {steps} and {batch_size}")
  rng = np.random.default_rng(seed)
  variables = sci.init_sci(seed, dataset.height, dataset.width)
  tx, step = make_step(learning_rate)
  opt_state = tx.init(variables["params"])
  losses = []
  bar = Progress("train-enhancer", steps, "steps", enabled=progress)
  for _ in range(steps):
    indices = rng.integers(0, len(dataset), batch_size)
    images = np.stack([dataset.sample(int(i))["images"][0] for i in indices]).astype(np.float32)
    variables, opt_state, loss = step(variables, opt_state, images)
    losses.append(float(loss))
    if not np.isfinite(losses[-1]):
      raise ValueError(f"train-enhancer: the SCI loss became {losses[-1]} at step {len(losses)}")
    bar.advance(1, f"loss {losses[-1]:.4f}")
  bar.close()
  return estimator_variables(variables), losses
