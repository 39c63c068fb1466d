"""Manual and DWA task weighting, with GradNorm's interface (see vitacphys_jax.gradnorm).

- `manual(num_tasks, weights)`: fixed weights (the paper's "manual" row uses equal weights).
- `dwa(num_tasks, steps_per_epoch, temperature=2.0)`: Dynamic Weight Averaging (Liu et al., CVPR
  2019). With L_i(e) the average loss of task i over epoch e, the weights of epoch e >= 2 are

      w_i = T exp(r_i / tau) / sum_j exp(r_j / tau),   r_i = L_i(e-1) / L_i(e-2),

  and 1 during the first two epochs; they sum to T. `update` is called once per training step with
  that step's losses; the epoch ends after `steps_per_epoch` calls.

`make_weighting(train_cfg, num_tasks, steps_per_epoch)` picks the transform a TrainConfig names.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from vitacphys_jax.config import TrainConfig
from vitacphys_jax.gradnorm import WeightingTransform, check_task_losses, gradnorm


class ManualState(NamedTuple):
    weights: jax.Array  # (T,)


class DWAState(NamedTuple):
    weights: jax.Array  # (T,) weights of the current epoch
    loss_sum: jax.Array  # (T,) running sum of this epoch's losses
    count: jax.Array  # () int32 steps seen in this epoch
    last: jax.Array  # (T,) average losses of the last finished epoch
    before_last: jax.Array  # (T,) of the one before
    epochs: jax.Array  # () int32 finished epochs


def manual(num_tasks: int, weights: Sequence[float] | None = None) -> WeightingTransform:
    """Fixed task weights (default: all 1). `update` ignores its inputs."""
    if not isinstance(num_tasks, int) or num_tasks < 1:
        raise ValueError(f"manual: num_tasks must be a positive int, got {num_tasks!r}")
    w = [1.0] * num_tasks if weights is None else [float(x) for x in weights]
    if len(w) != num_tasks or any(x < 0 for x in w):
        raise ValueError(f"manual: need {num_tasks} non-negative weights, got {weights!r}")

    def init() -> ManualState:
        return ManualState(jnp.asarray(w, jnp.float32))

    def update(state: ManualState, *, task_grads: Any = None, task_losses: jax.Array):
        del task_grads
        check_task_losses(task_losses, num_tasks)
        return state.weights, state

    return WeightingTransform(init, update)


def dwa(num_tasks: int, steps_per_epoch: int, temperature: float = 2.0) -> WeightingTransform:
    """Dynamic Weight Averaging over epoch-average losses; `task_grads` is accepted and ignored."""
    if not isinstance(num_tasks, int) or num_tasks < 1:
        raise ValueError(f"dwa: num_tasks must be a positive int, got {num_tasks!r}")
    if not isinstance(steps_per_epoch, int) or steps_per_epoch < 1:
        raise ValueError(f"dwa: steps_per_epoch must be a positive int, got {steps_per_epoch!r}")
    if not temperature > 0:
        raise ValueError(f"dwa: temperature must be > 0, got {temperature!r}")

    def init() -> DWAState:
        ones = jnp.ones((num_tasks,), jnp.float32)
        zero = jnp.zeros((), jnp.int32)
        return DWAState(ones, jnp.zeros_like(ones), zero, ones, ones, zero)

    def update(state: DWAState, *, task_grads: Any = None, task_losses: jax.Array):
        del task_grads
        losses = check_task_losses(task_losses, num_tasks)
        loss_sum = state.loss_sum + losses
        count = state.count + 1
        epoch_done = count >= steps_per_epoch
        average = loss_sum / count.astype(jnp.float32)
        last = jnp.where(epoch_done, average, state.last)
        before_last = jnp.where(epoch_done, state.last, state.before_last)
        epochs = state.epochs + epoch_done.astype(jnp.int32)
        softmax = jax.nn.softmax((last / before_last) / temperature)
        weights = jnp.where(epochs >= 2, num_tasks * softmax, jnp.ones_like(losses))
        new_state = DWAState(
            weights=weights,
            loss_sum=jnp.where(epoch_done, jnp.zeros_like(loss_sum), loss_sum),
            count=jnp.where(epoch_done, jnp.zeros_like(count), count),
            last=last,
            before_last=before_last,
            epochs=epochs,
        )
        return weights, new_state

    return WeightingTransform(init, update)


def make_weighting(
    train_cfg: TrainConfig, num_tasks: int, steps_per_epoch: int | None = None
) -> WeightingTransform:
    """The task-weighting transform `train_cfg.task_weighting` names (DWA needs steps_per_epoch)."""
    if train_cfg.task_weighting == "gradnorm":
        return gradnorm(num_tasks, train_cfg.gradnorm_alpha, train_cfg.gradnorm_lr)
    if train_cfg.task_weighting == "manual":
        return manual(num_tasks, train_cfg.manual_weights)
    if steps_per_epoch is None:
        raise ValueError("task_weighting='dwa' needs steps_per_epoch (DWA works on epoch averages)")
    return dwa(num_tasks, steps_per_epoch, train_cfg.dwa_temperature)
