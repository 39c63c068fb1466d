"""GradNorm (Chen et al., ICML 2018): an optax-style pair of pure functions over a NamedTuple state.

With task weights w (starting at 1), unweighted task losses L_i(t) and their first values L_i(0),
and g_i the gradient of L_i with respect to the weights W of the last shared layer:

    G_i   = w_i ||g_i||                      (||.|| over all of W, flattened)
    r_i   = (L_i(t) / L_i(0)) / mean_j (L_j(t) / L_j(0))
    L_grad = sum_i | G_i - mean(G) r_i^alpha |      (the target mean(G) r_i^alpha held constant)

The weights, and only the weights, take one step of their own optimiser (Adam, lr 5e-4 in the
paper) on L_grad; then they are renormalised to sum to the number of tasks. The network's own
update uses the gradient of sum_i w_i L_i with w held constant at the value before this update.

    transform = gradnorm(3)
    state = transform.init()
    weights, state = transform.update(state, task_grads=g_TxP, task_losses=losses_T)
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import optax


class GradNormState(NamedTuple):
    weights: jax.Array  # (T,) current task weights, summing to T
    initial_losses: jax.Array  # (T,) L_i(0); meaningful once `started`
    started: jax.Array  # () bool: L_i(0) has been recorded
    opt_state: optax.OptState  # the weight optimiser's state


class WeightingTransform(NamedTuple):
    """`init() -> state`; `update(state, *, task_grads, task_losses) -> (weights, state)`.

    `state.weights` are the weights to use for the current step; `update` returns those for the
    next one.
    """

    init: Callable[[], Any]
    update: Callable[..., tuple[jax.Array, Any]]


def per_task_grad_norms(task_grads: Any, num_tasks: int) -> jax.Array:
    """(T,) L2 norms of per-task gradients given as a pytree (or array) with a leading task axis."""
    leaves = jax.tree.leaves(task_grads)
    if not leaves:
        raise ValueError("task_grads is empty")
    squares = []
    for leaf in leaves:
        if leaf.ndim == 0 or leaf.shape[0] != num_tasks:
            raise ValueError(
                f"task_grads leaves need a leading task axis of size {num_tasks}, got shape "
                f"{leaf.shape}"
            )
        x = leaf.astype(jnp.float32).reshape(num_tasks, -1)
        squares.append(jnp.sum(x * x, axis=1))
    return jnp.sqrt(sum(squares))


def check_task_losses(task_losses: jax.Array, num_tasks: int) -> jax.Array:
    losses = jnp.asarray(task_losses, jnp.float32)
    if losses.shape != (num_tasks,):
        raise ValueError(f"task_losses must have shape ({num_tasks},), got {losses.shape}")
    return losses


def gradnorm(
    num_tasks: int,
    alpha: float = 1.5,
    learning_rate: float = 5e-4,
    *,
    optimizer: optax.GradientTransformation | None = None,
) -> WeightingTransform:
    """GradNorm task weighting.

    Args:
      num_tasks: T >= 2.
      alpha: asymmetry (1.5 in the paper; 0 pulls all G_i to their mean).
      learning_rate: learning rate of the weights' Adam.
      optimizer: replaces Adam(learning_rate) for the weights if given.

    `update(state, *, task_grads, task_losses)`: `task_grads` are the gradients of the UNWEIGHTED
    losses with respect to the last shared layer, a pytree or array whose leaves have a leading
    (T,) axis; `task_losses` is (T,). Returns (new_weights (T,), new_state).
    """
    if not isinstance(num_tasks, int) or num_tasks < 2:
        raise ValueError(f"gradnorm: num_tasks must be an int >= 2, got {num_tasks!r}")
    if not alpha >= 0:
        raise ValueError(f"gradnorm: alpha must be >= 0, got {alpha!r}")
    if not learning_rate > 0:
        raise ValueError(f"gradnorm: learning_rate must be > 0, got {learning_rate!r}")
    opt = optimizer if optimizer is not None else optax.adam(learning_rate)

    def init() -> GradNormState:
        weights = jnp.ones((num_tasks,), jnp.float32)
        return GradNormState(
            weights=weights,
            initial_losses=jnp.ones((num_tasks,), jnp.float32),
            started=jnp.zeros((), jnp.bool_),
            opt_state=opt.init(weights),
        )

    def update(state: GradNormState, *, task_grads: Any, task_losses: jax.Array):
        losses = check_task_losses(task_losses, num_tasks)
        initial = jnp.where(state.started, state.initial_losses, losses)
        norms = per_task_grad_norms(task_grads, num_tasks)
        ratio = losses / initial
        r = ratio / jnp.mean(ratio)

        def l_grad(w):
            g_norms = w * norms
            target = jax.lax.stop_gradient(jnp.mean(g_norms) * r**alpha)
            return jnp.sum(jnp.abs(g_norms - target))

        grad_w = jax.grad(l_grad)(state.weights)
        updates, opt_state = opt.update(grad_w, state.opt_state, state.weights)
        weights = optax.apply_updates(state.weights, updates)
        weights = weights * (num_tasks / jnp.sum(weights))
        new_state = GradNormState(weights, initial, jnp.ones((), jnp.bool_), opt_state)
        return weights, new_state

    return WeightingTransform(init, update)
