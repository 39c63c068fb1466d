"""Training S seeds of a grasping policy with the library's training loop, with validation.

`fit` wires `objective.make_chunk_step` into `training_loop.run`: the schedule's
`train_config.steps` are cut into `epochs` evaluation periods; each period's batches are drawn on
the host from a generator seeded by (data seed, epoch) (so that a resumed run replays the data
order), as ACT samples them: an episode uniformly, then a frame uniformly in it. After each
period the validation score is the action L1 of the deployed network (eval mode, z = 0: what
runs in closed loop) on fixed frames of the validation demonstrations, in normalised units, and
model selection keeps each seed's parameters of its lowest score.
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Callable
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from vitacphys_jax import training_loop
from vitacphys_jax.policy import objective
from vitacphys_jax.policy.config import PolicyConfig, PolicyTrainConfig

MAX_CHUNK_STEPS = 100


@dataclasses.dataclass(frozen=True)
class FitResult:
    """What `fit` returns: the final seed-stacked state, the normaliser, the loop's history and
    per seed the selected {"params", "batch_stats"} (seed-stacked) and their 1-based epochs."""

    state: objective.PolicyState
    normaliser: objective.Normaliser
    history: list[dict]
    selected: Any
    selected_epochs: list[int]
    seconds: dict


def valid_mask(data: objective.PolicyData) -> np.ndarray:
    """(N, T) bool: t < length."""
    length = np.asarray(data.length)
    return np.arange(data.proprio.shape[1])[None, :] < length[:, None]


def fit_data_normaliser(data: objective.PolicyData) -> objective.Normaliser:
    """The normaliser of the training frames (tactile statistics when the data has features)."""
    feats = None if data.tactile_features is None else np.asarray(data.tactile_features)
    return objective.fit_normaliser(
        np.asarray(data.proprio), np.asarray(data.action), valid_mask(data), feats
    )


def sample_indices(
    length_N: np.ndarray, shape: tuple[int, ...], rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray]:
    """(ep, t) int32 arrays of `shape`: episodes uniform over N, frames uniform in [0, length)."""
    length_N = np.asarray(length_N, np.int64)
    ep = rng.integers(0, len(length_N), size=shape)
    t = np.floor(rng.random(size=shape) * length_N[ep]).astype(np.int64)
    return ep.astype(np.int32), np.minimum(t, length_N[ep] - 1).astype(np.int32)


def validation_frames(length_N: np.ndarray, stride: int, batch: int):
    """Fixed (ep, t) batches (n, batch) over every `stride`-th frame of each episode, the last
    batch padded by repeating its first entry, and a (n, batch) weight (0 on the padding)."""
    ep = np.concatenate([np.full(len(range(0, n, stride)), e) for e, n in enumerate(length_N)])
    t = np.concatenate([np.arange(0, n, stride) for n in length_N])
    n_batches = -(-len(ep) // batch)
    pad = n_batches * batch - len(ep)
    weight = np.concatenate([np.ones(len(ep)), np.zeros(pad)])
    ep, t = np.concatenate([ep, np.full(pad, ep[0])]), np.concatenate([t, np.full(pad, t[0])])
    shape = (n_batches, batch)
    return (
        ep.reshape(shape).astype(np.int32),
        t.reshape(shape).astype(np.int32),
        weight.reshape(shape).astype(np.float32),
    )


def make_validation(
    config: PolicyConfig,
    train_config: PolicyTrainConfig,
    val: objective.PolicyData,
    normaliser: objective.Normaliser,
    *,
    stride: int = 4,
    batch: int = 32,
) -> Callable[[Any, Any], jax.Array]:
    """`score(params_S, batch_stats_S) -> (S,)` mean action L1 (normalised units, valid chunk
    entries) of the deployed network on every `stride`-th frame of the validation episodes."""
    ep, t, w = validation_frames(np.asarray(val.length), stride, batch)

    def one_seed(params, batch_stats, val, normaliser, ep, t, w):
        def body(acc, xs):
            ep_B, t_B, w_B = xs
            b = objective.sample_batch(
                val, ep_B, t_B, None, config, train_config, normaliser, train=False
            )
            pred = objective.predict(params, batch_stats, b, config)
            valid = (~b["action_pad"])[..., None].astype(jnp.float32) * w_B[:, None, None]
            err = jnp.sum(jnp.abs(pred - b["actions"]) * valid)
            return (acc[0] + err, acc[1] + jnp.sum(valid) * pred.shape[-1]), None

        (err, count), _ = jax.lax.scan(body, (0.0, 0.0), (ep, t, w))
        return err / jnp.maximum(count, 1.0)

    program = jax.jit(jax.vmap(one_seed, in_axes=(0, 0, None, None, None, None, None)))
    ep, t, w = jnp.asarray(ep), jnp.asarray(t), jnp.asarray(w)
    return lambda params_S, stats_S: program(params_S, stats_S, val, normaliser, ep, t, w)


def fit(
    data: objective.PolicyData,
    val: objective.PolicyData | None,
    config: PolicyConfig,
    train_config: PolicyTrainConfig,
    seeds: list[int],
    checkpoint_dir: str | Path,
    *,
    epochs: int = 10,
    data_seed: int = 0,
    resume: bool = False,
    controls: training_loop.Controls | None = None,
    on_chunk: Callable | None = None,
    fingerprint: str = "",
) -> FitResult:
    """Train one policy per seed (vmapped) on `data`, validating on `val` after each of the
    `epochs` periods (`train_config.steps` must be divisible by epochs). Returns `FitResult`;
    raises `training_loop.RunIncomplete` when `controls` stop it early (resume=True goes on)."""
    tc = train_config
    if tc.steps % epochs:
        raise ValueError(f"train_config.steps={tc.steps} is not divisible by epochs={epochs}")
    s = len(seeds)
    normaliser = fit_data_normaliser(data)
    length = np.asarray(data.length)
    ep0, t0 = sample_indices(length, (tc.batch_size,), np.random.default_rng(0))
    example = objective.sample_batch(data, ep0, t0, None, config, tc, normaliser, train=False)
    keys = jnp.stack([jax.random.key(int(seed)) for seed in seeds])
    state = objective.create_states(keys, config, tc, example)
    step = objective.make_chunk_step(config, tc, data, normaliser, s)
    k, n_chunks = training_loop.plan_chunks(tc.steps // epochs, MAX_CHUNK_STEPS)

    @functools.cache
    def chunks(epoch: int):
        rng = np.random.default_rng([data_seed, epoch])
        ep, t = sample_indices(length, (n_chunks, s, k, tc.batch_size), rng)
        return [(ep[c], t[c]) for c in range(n_chunks)]

    score = None if val is None else make_validation(config, tc, val, normaliser)

    def on_epoch_end(state, epoch):
        if score is None:
            return training_loop.EpochEnd({})
        l1 = np.asarray(score(state.params, state.batch_stats))
        return training_loop.EpochEnd({"val_l1": l1.tolist()}, l1)

    logged = ("loss", "loss/l1", "loss/kl") + (("loss/tactile",) if config.uses_tactile else ())
    result = training_loop.run(
        state,
        step,
        chunks,
        config=training_loop.LoopConfig(
            epochs=epochs, chunks_per_epoch=n_chunks, chunk_steps=k, num_seeds=s, logged=logged
        ),
        checkpoint_dir=checkpoint_dir,
        fingerprint=fingerprint,
        resume=resume,
        controls=training_loop.Controls() if controls is None else controls,
        hooks=training_loop.Hooks(on_chunk=on_chunk, on_epoch_end=on_epoch_end),
        select=(lambda st: {"params": st.params, "batch_stats": st.batch_stats})
        if score is not None
        else None,
    )
    selected = result.selected
    if selected is None:
        selected = {"params": result.state.params, "batch_stats": result.state.batch_stats}
    return FitResult(
        state=result.state,
        normaliser=normaliser,
        history=result.history,
        selected=selected,
        selected_epochs=result.selected_epochs or [epochs] * s,
        seconds=result.seconds,
    )


def seed_variables(fit_result: FitResult, i: int) -> dict:
    """{"params", "batch_stats", "normaliser"} of seed index i (the selected epoch's), for
    `controller.step`."""
    sel = jax.tree.map(lambda x: x[i], fit_result.selected)
    return {**sel, "normaliser": fit_result.normaliser}
