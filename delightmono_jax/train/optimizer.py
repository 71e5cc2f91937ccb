"""One Adam per parameter group (``optax.partition`` on the top-level group names), staircase decay by epoch."""
import jax
import optax


def learning_rate_schedule(optim_cfg, steps_per_epoch: int) -> optax.Schedule:
  """``lr * decay_factor ** floor(step / (decay_every_epochs * steps_per_epoch))``."""
  return optax.exponential_decay(optim_cfg.learning_rate, transition_steps=optim_cfg.decay_every_epochs * steps_per_epoch,
                                 decay_rate=optim_cfg.decay_factor, staircase=True)


def make_optimizer(optim_cfg, groups, steps_per_epoch: int, frozen=()) -> optax.GradientTransformation:
  """Each group gets its own Adam state (b1, b2 from the config) over the same schedule; ``frozen`` groups (those
  no enabled term trains, whose Adam update would be exactly zero) get none and are left unchanged."""
  schedule = learning_rate_schedule(optim_cfg, steps_per_epoch)

  def group_tx():
    chain = [optax.clip_by_global_norm(optim_cfg.grad_clip_norm)] if optim_cfg.grad_clip_norm > 0 else []
    return optax.chain(*chain, optax.adam(schedule, b1=optim_cfg.b1, b2=optim_cfg.b2))

  def labels(params):
    return {group: jax.tree.map(lambda _, g=group: g, params[group]) for group in params}

  return optax.partition({group: optax.set_to_zero() if group in frozen else group_tx() for group in groups},
                         labels)
