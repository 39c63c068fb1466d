"""A policy scored as it executes, on recorded demonstrations (teacher forcing): for choosing the
chunk size, the KL weight, the property noise and the execution mode on validation data.

The training loop's validation score (`training.make_validation`) is the L1 over a chunk's
entries, which compares networks of one chunk size only: a longer chunk is scored on actions
further ahead. This score replays each episode frame by frame instead:

1. at every frame t < length the network predicts its chunk from the recorded observation of
   frame t (`objective.sample_batch`, eval mode, z = 0, as in the closed loop);
2. the executor turns the chunks into one action per frame (`ensemble.execution_step`, the same
   function the closed loop's controller runs: temporal ensembling or open-loop chunks);
3. the score is the mean absolute error of those actions against the demonstration's own, in
   normalised units (`objective.normalise_action`), over the valid frames of all episodes.

So every configuration is scored on the same quantity, the action sent at each frame. What it
cannot see is the closed loop's feedback (the policy's own states, a slipping object): it ranks
settings on the demonstrations' states, cheaply, before any closed-loop trial is spent.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp

from vitacphys_jax.policy import ensemble, objective
from vitacphys_jax.policy.config import PolicyConfig, PolicyTrainConfig


def episode_chunks(
    variables: dict,
    data: objective.PolicyData,
    config: PolicyConfig,
    train_config: PolicyTrainConfig,
    *,
    batch: int = 32,
) -> jax.Array:
    """(N, T, k, A) float32 normalised chunks at every frame of every episode (frames at or past
    an episode's length repeat its last frame; `executed_l1` masks them).

    variables: {"params", "batch_stats", "normaliser"} of one seed (`training.seed_variables`).
    """
    n, t_max = data.action.shape[:2]
    ep = jnp.repeat(jnp.arange(n, dtype=jnp.int32), t_max)
    t = jnp.tile(jnp.arange(t_max, dtype=jnp.int32), n)
    t = jnp.minimum(t, data.length[ep] - 1)  # sample_batch needs t < length
    pad = -len(ep) % batch
    ep_xB = jnp.concatenate([ep, jnp.zeros((pad,), jnp.int32)]).reshape(-1, batch)
    t_xB = jnp.concatenate([t, jnp.zeros((pad,), jnp.int32)]).reshape(-1, batch)

    def block(_, xs):
        b = objective.sample_batch(
            data, *xs, None, config, train_config, variables["normaliser"], train=False
        )
        return None, objective.predict(variables["params"], variables["batch_stats"], b, config)

    _, chunks = jax.lax.scan(block, None, (ep_xB, t_xB))
    chunks = chunks.reshape(-1, *chunks.shape[2:])[: n * t_max]
    return chunks.reshape(n, t_max, *chunks.shape[1:])


def executed_actions(chunks_TkA: jax.Array, execution: ensemble.ExecutionConfig) -> jax.Array:
    """(T, A): the action the executor sends at each frame of one episode, given the chunk the
    network predicted at each frame (`chunks_TkA`, (T, k, A))."""
    _, k, a = chunks_TkA.shape

    def frame(state, chunk_kA):
        state, action_A, _ = ensemble.execution_step(execution, state, chunk_kA)
        return state, action_A

    _, actions = jax.lax.scan(frame, ensemble.execution_init(execution, k, a), chunks_TkA)
    return actions


def executed_l1(
    variables: dict,
    data: objective.PolicyData,
    config: PolicyConfig,
    train_config: PolicyTrainConfig,
    execution: ensemble.ExecutionConfig,
    *,
    batch: int = 32,
) -> jax.Array:
    """() float32: mean |executed action - demonstrated action| (normalised units, every action
    dimension) over the valid frames of `data`'s episodes."""
    chunks = episode_chunks(variables, data, config, train_config, batch=batch)
    actions = jax.vmap(executed_actions, in_axes=(0, None))(chunks, execution)
    target = objective.normalise_action(variables["normaliser"], data.action)
    valid_NT1 = (jnp.arange(data.action.shape[1])[None, :] < data.length[:, None])[..., None]
    count = jnp.sum(valid_NT1) * actions.shape[-1]
    return jnp.sum(jnp.abs(actions - target) * valid_NT1) / jnp.maximum(count, 1)


def make_executed_l1(
    config: PolicyConfig,
    train_config: PolicyTrainConfig,
    execution: ensemble.ExecutionConfig,
    *,
    batch: int = 32,
) -> Any:
    """`executed_l1` jitted for one configuration: `score(variables, data) -> ()`."""
    return jax.jit(
        lambda variables, data: executed_l1(
            variables, data, config, train_config, execution, batch=batch
        )
    )
