"""Chunk execution (`policy/ensemble.py`) against brute-force NumPy references that keep every
chunk: ACT's temporal ensembling recomputed per step, and LeRobot's open-loop action queue."""

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from vitacphys_jax.policy import ensemble

K, A, T = 5, 3, 20
COEFFS = (0.0, 0.01, 0.5, -0.3)


def _chunks(seed=0, t=T):
    return np.random.default_rng(seed).normal(size=(t, K, A)).astype(np.float32)


def _reference_ensemble(chunks_TkA, m):
    """ACT's Algorithm 2 the slow way: at step t, the predictions for t from the chunks made at
    steps max(0, t-k+1)..t, oldest first, weighted exp(-m i) with i = 0 the oldest."""
    n_steps, k, _ = chunks_TkA.shape
    out = []
    for t in range(n_steps):
        preds = [chunks_TkA[s, t - s] for s in range(max(0, t - k + 1), t + 1)]  # oldest first
        w = np.exp(-m * np.arange(len(preds)))
        out.append((w[:, None] * np.stack(preds)).sum(0) / w.sum())
    return np.stack(out)


def _run_ensemble(chunks_TkA, m):
    def step(state, chunk_kA):
        return ensemble.update(state, chunk_kA)

    _, actions_TA = jax.lax.scan(step, ensemble.init(K, A, m), jnp.asarray(chunks_TkA))
    return actions_TA


@pytest.mark.parametrize("m", COEFFS)
def test_ensemble_matches_brute_force_under_jit(m):
    chunks = _chunks(seed=1)
    got = jax.jit(_run_ensemble, static_argnums=1)(chunks, m)
    chex.assert_shape(got, (T, A))
    np.testing.assert_allclose(got, _reference_ensemble(chunks.astype(np.float64), m), atol=1e-5)


def test_ensemble_first_action_and_oldest_weighs_most():
    chunks = _chunks(seed=2, t=2)
    state = ensemble.init(K, A, 0.01)
    state, a0 = ensemble.update(state, chunks[0])
    np.testing.assert_allclose(a0, chunks[0, 0])  # only one prediction: it is the action
    _, a1 = ensemble.update(state, chunks[1])
    w_old, w_new = 1.0, np.exp(-0.01)  # the older prediction (from step 0) gets exp(0) = 1
    want = (w_old * chunks[0, 1] + w_new * chunks[1, 0]) / (w_old + w_new)
    np.testing.assert_allclose(a1, want, rtol=1e-6)


def test_ensemble_vmap_over_episodes_and_coeffs():
    chunks_BTkA = np.stack([_chunks(seed=10 + b) for b in range(len(COEFFS))])
    states = jax.vmap(lambda m: ensemble.init(K, A, 0.0)._replace(coeff=m))(
        jnp.asarray(COEFFS, jnp.float32)
    )
    chex.assert_shape(states.weighted_sum_kA, (len(COEFFS), K, A))

    def run(state, chunks_TkA):
        return jax.lax.scan(ensemble.update, state, chunks_TkA)[1]

    got = jax.jit(jax.vmap(run))(states, jnp.asarray(chunks_BTkA))
    chex.assert_shape(got, (len(COEFFS), T, A))
    for b, m in enumerate(COEFFS):
        want = _reference_ensemble(chunks_BTkA[b].astype(np.float64), m)
        np.testing.assert_allclose(got[b], want, atol=1e-5)


def test_ensemble_state_stays_bounded():
    state = ensemble.init(K, A, 0.01)
    for chunk in _chunks(seed=3):
        state, _ = ensemble.update(state, chunk)
    # slot s of the state has seen the chunks of the last k - s steps
    np.testing.assert_array_equal(state.count_k, [4, 3, 2, 1, 0])


def _queue_step(state, chunk_kA):
    state, action_A, queried = ensemble.queue_update(state, chunk_kA)
    return state, (action_A, queried)


def _reference_queue(chunks_TkA, n):
    actions, queried, current = [], [], None
    for t, chunk in enumerate(chunks_TkA):
        if t % n == 0:
            current = chunk
        actions.append(current[t % n])
        queried.append(t % n == 0)
    return np.stack(actions), np.array(queried)


@pytest.mark.parametrize("n", [1, 3, K])
def test_open_loop_queue(n):
    chunks = _chunks(seed=4)

    def run(chunks_TkA):
        return jax.lax.scan(_queue_step, ensemble.init_queue(K, A, n), chunks_TkA)[1]

    actions, queried = jax.jit(run)(jnp.asarray(chunks))
    want_actions, want_queried = _reference_queue(chunks, n)
    np.testing.assert_array_equal(actions, want_actions)
    np.testing.assert_array_equal(queried, want_queried)
    if n == 3:  # chunk 0's first three actions, then chunk 3's
        np.testing.assert_array_equal(actions[:3], chunks[0, :3])
        np.testing.assert_array_equal(actions[3:6], chunks[3, :3])


def test_open_loop_queue_vmap():
    chunks_BTkA = np.stack([_chunks(seed=20 + b) for b in range(3)])
    state = ensemble.init_queue(K, A, 2)
    states = jax.tree.map(lambda x: jnp.broadcast_to(x, (3, *x.shape)), state)
    run = jax.vmap(lambda s, c: jax.lax.scan(_queue_step, s, c)[1])
    actions, queried = jax.jit(run)(states, jnp.asarray(chunks_BTkA))
    chex.assert_shape(actions, (3, T, A))
    for b in range(3):
        want_actions, want_queried = _reference_queue(chunks_BTkA[b], 2)
        np.testing.assert_array_equal(actions[b], want_actions)
        np.testing.assert_array_equal(queried[b], want_queried)


def test_execution_entry_point():
    chunks = _chunks(seed=5)
    for config in (
        ensemble.ExecutionConfig(),
        ensemble.ExecutionConfig(mode="open_loop", n_action_steps=2),
        ensemble.ExecutionConfig(mode="open_loop"),  # the whole chunk
    ):
        state = ensemble.execution_init(config, K, A)
        step = jax.jit(lambda s, c, config=config: ensemble.execution_step(config, s, c))
        got, flags = [], []
        for chunk in chunks:
            state, action, queried = step(state, chunk)
            got.append(action)
            flags.append(queried)
        if config.mode == "ensemble":
            want = _reference_ensemble(chunks.astype(np.float64), config.coeff)
            np.testing.assert_allclose(np.stack(got), want, atol=1e-5)
            assert all(bool(q) for q in flags)
        else:
            want, want_q = _reference_queue(chunks, config.n_action_steps or K)
            np.testing.assert_array_equal(np.stack(got), want)
            np.testing.assert_array_equal(np.array(flags), want_q)


@pytest.mark.parametrize(
    "kwargs",
    [
        {"mode": "receding"},
        {"coeff": float("nan")},
        {"mode": "open_loop", "n_action_steps": 0},
        {"mode": "open_loop", "n_action_steps": 2.0},
        {"mode": "ensemble", "n_action_steps": 10},
    ],
)
def test_config_validation(kwargs):
    with pytest.raises(ValueError):
        ensemble.ExecutionConfig(**kwargs)


def test_shape_and_size_validation():
    with pytest.raises(ValueError, match="n_action_steps"):
        ensemble.execution_init(ensemble.ExecutionConfig("open_loop", n_action_steps=6), K, A)
    with pytest.raises(ValueError, match="chunk"):
        ensemble.init(0, A)
    with pytest.raises(ValueError, match="shape"):
        ensemble.update(ensemble.init(K, A), np.zeros((K + 1, A), np.float32))
    with pytest.raises(ValueError, match="shape"):
        ensemble.queue_update(ensemble.init_queue(K, A, 2), np.zeros((K, A + 1), np.float32))
