"""Executing predicted action chunks, one 30 Hz frame at a time, as explicit state.

The policy predicts a chunk of k future actions `(k, A)` at every frame. Two ways to turn those
chunks into one action per frame, each a pair of pure functions over a NamedTuple state (jit and
vmap them; batch episodes by vmapping `update` over a batched state):

**Temporal ensembling** (ACT's Algorithm 2, LeRobot's `ACTTemporalEnsembler`). The action for
step t is the weighted mean of the predictions for step t made at steps t-k+1..t (as many of
those as exist), with weights w_i = exp(-m i) where i = 0 is the OLDEST prediction: with the
original m = 0.01 older predictions weigh slightly more, m = 0 is a plain mean, m < 0 favours
new predictions. The state keeps, for the next k steps, the weighted sums `(k, A)`, the sums of
weights `(k,)` and the number of predictions so far `(k,)`; a prediction that is the j-th one
for its step (j = 0, 1, ...) enters with weight exp(-m j). Memory is O(k A), no chunk history.
LeRobot keeps the running weighted mean instead of the sum; the two are equal in exact
arithmetic.

    state = init(chunk=30, action_dim=6, coeff=0.01)
    state, action_A = update(state, chunk_kA)           # every frame

**Open-loop chunks** (LeRobot's action queue, `n_action_steps`). When the queue is empty (the
first call, or after n_action_steps actions), the given chunk is taken and its first
n_action_steps actions are executed one per call; in between, the given chunk is ignored
(`queried` says which calls used theirs, so a caller may skip the policy on the others).

    state = init_queue(chunk=30, action_dim=6, n_action_steps=10)
    state, action_A, queried = queue_update(state, chunk_kA)

`ExecutionConfig` chooses between them: `execution_init(config, chunk, action_dim)` and
`execution_step(config, state, chunk_kA) -> (state, action_A, queried)`.
"""

from __future__ import annotations

import dataclasses
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp

MODES = ("ensemble", "open_loop")


class EnsembleState(NamedTuple):
    """Temporal-ensembling accumulators; slot s is the step s frames after the next action.

    weighted_sum_kA: sum over predictions of w * action, float32. weight_sum_k: sum of w.
    count_k: int32 predictions so far per slot. coeff: () float32, the m of w_j = exp(-m j)
    (an array, so states with different m can be vmapped together).
    """

    weighted_sum_kA: jax.Array
    weight_sum_k: jax.Array
    count_k: jax.Array
    coeff: jax.Array


class QueueState(NamedTuple):
    """Open-loop action queue.

    chunk_kA: float32, the chunk being executed. index: () int32, the next action to execute in
    it (`n_action_steps` = empty). n_action_steps: () int32, how many of its actions to execute.
    """

    chunk_kA: jax.Array
    index: jax.Array
    n_action_steps: jax.Array


def _check_sizes(chunk: int, action_dim: int) -> None:
    if not isinstance(chunk, int) or chunk < 1:
        raise ValueError(f"chunk={chunk!r} must be an int >= 1")
    if not isinstance(action_dim, int) or action_dim < 1:
        raise ValueError(f"action_dim={action_dim!r} must be an int >= 1")


def _check_chunk(chunk_kA, expected: tuple[int, ...]) -> jax.Array:
    chunk_kA = jnp.asarray(chunk_kA, jnp.float32)
    if chunk_kA.shape != expected:
        raise ValueError(f"chunk_kA has shape {chunk_kA.shape}, the state expects {expected}")
    return chunk_kA


# ---------------------------------------------------------------------------------------------
# Temporal ensembling


def init(chunk: int, action_dim: int, coeff: float = 0.01) -> EnsembleState:
    """Empty accumulators for chunks of `chunk` actions of `action_dim` values; `coeff` = m."""
    _check_sizes(chunk, action_dim)
    if not math.isfinite(coeff):
        raise ValueError(f"coeff={coeff!r} must be finite")
    return EnsembleState(
        weighted_sum_kA=jnp.zeros((chunk, action_dim), jnp.float32),
        weight_sum_k=jnp.zeros((chunk,), jnp.float32),
        count_k=jnp.zeros((chunk,), jnp.int32),
        coeff=jnp.float32(coeff),
    )


def update(state: EnsembleState, chunk_kA) -> tuple[EnsembleState, jax.Array]:
    """Add this frame's chunk `(k, A)` (its row s predicts the step s frames ahead), return the
    ensembled action `(A,)` float32 for the current step and the state for the next one."""
    chunk_kA = _check_chunk(chunk_kA, state.weighted_sum_kA.shape)
    w_k = jnp.exp(-state.coeff * state.count_k.astype(jnp.float32))
    sum_kA = state.weighted_sum_kA + w_k[:, None] * chunk_kA
    weight_k = state.weight_sum_k + w_k
    count_k = state.count_k + 1
    action_A = sum_kA[0] / weight_k[0]  # slot 0 always holds this frame's prediction: weight > 0

    def shift(x):  # drop slot 0, open an empty slot at the far end
        return jnp.concatenate([x[1:], jnp.zeros_like(x[:1])], axis=0)

    new_state = state._replace(
        weighted_sum_kA=shift(sum_kA), weight_sum_k=shift(weight_k), count_k=shift(count_k)
    )
    return new_state, action_A


# ---------------------------------------------------------------------------------------------
# Open-loop chunks


def init_queue(chunk: int, action_dim: int, n_action_steps: int) -> QueueState:
    """An empty queue: the first `queue_update` takes its chunk. 1 <= n_action_steps <= chunk."""
    _check_sizes(chunk, action_dim)
    if not isinstance(n_action_steps, int) or not 1 <= n_action_steps <= chunk:
        raise ValueError(f"n_action_steps={n_action_steps!r} must be an int in [1, chunk={chunk}]")
    return QueueState(
        chunk_kA=jnp.zeros((chunk, action_dim), jnp.float32),
        index=jnp.int32(n_action_steps),
        n_action_steps=jnp.int32(n_action_steps),
    )


def queue_update(state: QueueState, chunk_kA) -> tuple[QueueState, jax.Array, jax.Array]:
    """Next action `(A,)` float32 of the queue, refilled from `chunk_kA` `(k, A)` when empty.

    Returns (state, action_A, queried): queried () bool is True when this call took `chunk_kA`.
    """
    chunk_kA = _check_chunk(chunk_kA, state.chunk_kA.shape)
    queried = state.index >= state.n_action_steps
    current_kA = jnp.where(queried, chunk_kA, state.chunk_kA)
    index = jnp.where(queried, 0, state.index)
    action_A = current_kA[index]
    return state._replace(chunk_kA=current_kA, index=index + 1), action_A, queried


# ---------------------------------------------------------------------------------------------
# One entry point


@dataclasses.dataclass(frozen=True)
class ExecutionConfig:
    """How chunks become actions.

    Attributes:
      mode: "ensemble" (temporal ensembling, a new chunk used every frame) or "open_loop"
        (LeRobot's queue).
      coeff: temporal-ensembling m in w_i = exp(-m i), i = 0 the oldest prediction (ACT: 0.01).
        Used by "ensemble" only.
      n_action_steps: actions executed per chunk in "open_loop"; None means the whole chunk
        (LeRobot's default n_action_steps = chunk_size). "ensemble" uses one action of every
        chunk, so there it must be None or 1 (LeRobot raises on any other value with TE).
    """

    mode: str = "ensemble"
    coeff: float = 0.01
    n_action_steps: int | None = None

    def __post_init__(self):
        if self.mode not in MODES:
            raise ValueError(f"ExecutionConfig: mode={self.mode!r} not in {MODES}")
        if not isinstance(self.coeff, (int, float)) or not math.isfinite(self.coeff):
            raise ValueError(f"ExecutionConfig: coeff={self.coeff!r} must be a finite number")
        n = self.n_action_steps
        if n is not None and (not isinstance(n, int) or isinstance(n, bool) or n < 1):
            raise ValueError(f"ExecutionConfig: n_action_steps={n!r} must be None or an int >= 1")
        if self.mode == "ensemble" and n not in (None, 1):
            raise ValueError(
                f"ExecutionConfig: n_action_steps={n} with mode='ensemble' (it uses one action "
                "per chunk: leave None or 1)"
            )


def execution_init(
    config: ExecutionConfig, chunk: int, action_dim: int
) -> EnsembleState | QueueState:
    """The empty execution state of `config.mode` for chunks `(chunk, action_dim)`.

    Raises ValueError if open-loop `n_action_steps` exceeds `chunk`.
    """
    if config.mode == "ensemble":
        return init(chunk, action_dim, config.coeff)
    n = chunk if config.n_action_steps is None else config.n_action_steps
    return init_queue(chunk, action_dim, n)


def execution_step(
    config: ExecutionConfig, state: EnsembleState | QueueState, chunk_kA
) -> tuple[EnsembleState | QueueState, jax.Array, jax.Array]:
    """One frame: (state, action_A float32, queried () bool). In "ensemble" every chunk is used,
    so queried is always True. `config` is static (close over it or mark it static for jit)."""
    if config.mode == "ensemble":
        state, action_A = update(state, chunk_kA)
        return state, action_A, jnp.bool_(True)
    return queue_update(state, chunk_kA)
