"""Tactile summary features (`policy/tactile_summary.py`) against NumPy loops over taxels and
frames, on hand-made maps (one active taxel, an empty pad, a uniform patch) and random ones."""

import chex
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from vitacphys_jax.policy import tactile_summary as ts
from vitacphys_jax.sim import outcomes

R, C = 60, 40
A_3 = np.asarray(outcomes.OutcomeConfig().calib_a)
B_3 = np.asarray(outcomes.OutcomeConfig().calib_b)


def _reference_frame(tactile_HW):
    """The 18 features by explicit loops over each pad's taxels, float64."""
    out = []
    for p in range(3):
        pad = tactile_HW[p * R : (p + 1) * R].astype(np.float64)
        mass = total = 0.0
        active = 0
        sr = sc = 0.0
        for r in range(R):
            for c in range(C):
                v = pad[r, c]
                if v > 0:
                    active += 1
                    total += v
                    mass += v
                    sr += v * (r + 0.5) / R
                    sc += v * (c + 0.5) / C
        s = total / active / 255.0 if active else 0.0
        force = A_3[p] * s + B_3[p] if s > 0 else 0.0
        if mass > 0:
            mr, mc = sr / mass, sc / mass
            vr = sum(pad[r, c] * ((r + 0.5) / R - mr) ** 2 for r in range(R) for c in range(C))
            vc = sum(pad[r, c] * ((c + 0.5) / C - mc) ** 2 for r in range(R) for c in range(C))
            vr, vc = vr / mass, vc / mass
        else:
            mr = mc = 0.5
            vr = vc = 0.0
        out += [force, mr, mc, active / (R * C), vr, vc]
    return np.array(out)


def _hand_made():
    x = np.zeros((3 * R, C), np.uint8)
    x[10, 5] = 100  # thumb: one active taxel
    # index: empty
    x[2 * R + 20 : 2 * R + 30, 10:20] = 200  # middle: a uniform 10 x 10 patch
    return x


def _random_frames(n, seed=0):
    rng = np.random.default_rng(seed)
    x = rng.integers(0, 256, size=(n, 3 * R, C))
    x = np.where(rng.random(x.shape) < 0.7, 0, x)  # sparse, as contact patches are
    x[0, R : 2 * R] = 0  # one empty pad
    return x.astype(np.uint8)


def test_hand_made_maps():
    got = np.asarray(ts.frame_features(_hand_made()))
    chex.assert_shape(got, (18,))
    assert got.dtype == np.float32
    want = np.array(
        [
            [A_3[0] * 100 / 255 + B_3[0], 10.5 / R, 5.5 / C, 1 / (R * C), 0.0, 0.0],
            [0.0, 0.5, 0.5, 0.0, 0.0, 0.0],
            [
                A_3[2] * 200 / 255 + B_3[2],
                25 / R,
                15 / C,
                100 / (R * C),
                99 / 12 / R**2,
                99 / 12 / C**2,
            ],
        ]
    ).reshape(18)
    np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-7)
    np.testing.assert_allclose(got, _reference_frame(_hand_made()), rtol=1e-5, atol=1e-7)
    assert ts.FEATURE_NAMES[6] == "index_force_n" and len(ts.FEATURE_NAMES) == 18


def test_full_uniform_pad():
    x = np.full((3 * R, C), 37, np.uint8)
    f_P6 = np.asarray(ts.frame_features(x)).reshape(3, 6)
    np.testing.assert_allclose(
        f_P6[:, 1:4], np.tile([0.5, 0.5, 1.0], (3, 1)), rtol=1e-6
    )  # centre, all
    np.testing.assert_allclose(f_P6[:, 4], (R**2 - 1) / 12 / R**2, rtol=1e-5)
    np.testing.assert_allclose(f_P6[:, 5], (C**2 - 1) / 12 / C**2, rtol=1e-5)


def test_random_episode_against_loops_and_outcomes():
    frames = _random_frames(4, seed=1)
    got = np.asarray(jax.jit(ts.episode_features)(frames))
    chex.assert_shape(got, (4, 18))
    want = np.stack([_reference_frame(f) for f in frames])
    np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-6)
    # the three forces sum to the evaluator's calibrated grasp force
    total = [outcomes.grasp_force_n(outcomes.pad_readings(f)) for f in frames]
    np.testing.assert_allclose(got[:, 0::6].sum(1), total, rtol=1e-6)


def _reference_history(f_TF, t, H):
    rows = np.stack([f_TF[max(i, 0)] for i in range(t - H + 1, t + 1)])
    return np.concatenate([rows, rows - rows[0]], axis=1)


def _reference_future(f_TF, t, H, length, hist):
    rows = np.stack([f_TF[min(i, length - 1)] for i in range(t + 1, t + H + 1)])
    ref = f_TF[max(t - hist + 1, 0)]
    return np.concatenate([rows, rows - ref], axis=1)


T, H = 12, 4


@pytest.fixture(scope="module")
def features():
    return np.random.default_rng(2).normal(size=(T, 18)).astype(np.float32)


def test_history_and_future_with_traced_t(features):
    t_all = jnp.arange(T)
    hist = jax.jit(jax.vmap(lambda t: ts.history(features, t, H)))(t_all)
    chex.assert_shape(hist, (T, H, 36))
    length = 9  # frames 9..11 are padding
    fut = jax.jit(jax.vmap(lambda t, n: ts.future(features, t, H, n), in_axes=(0, None)))(
        t_all, length
    )
    fut6 = jax.jit(lambda t: ts.future(features, t, 3, length, history_len=6))(5)
    chex.assert_shape(fut, (T, H, 36))
    for t in range(T):
        np.testing.assert_allclose(hist[t], _reference_history(features, t, H), atol=1e-6)
        if t < length:
            np.testing.assert_allclose(
                fut[t], _reference_future(features, t, H, length, H), atol=1e-6
            )
    np.testing.assert_allclose(fut6, _reference_future(features, 5, 3, length, 6), atol=1e-6)
    np.testing.assert_array_equal(hist[0, :, 18:], 0.0)  # the clamp: every row is frame 0


def test_streaming_history_equals_history(features):
    def step(state, f):
        return ts.history_update(state, f)

    _, windows = jax.jit(lambda f: jax.lax.scan(step, ts.history_init(H), f))(features)
    chex.assert_shape(windows, (T, H, 36))
    for t in range(T):
        np.testing.assert_allclose(windows[t], ts.history(features, t, H), atol=0)


def test_streaming_vmap_over_episodes(features):
    batch = np.stack([features, features[::-1]])
    state = jax.tree.map(lambda x: jnp.broadcast_to(x, (2, *x.shape)), ts.history_init(H))
    run = jax.vmap(lambda s, f: jax.lax.scan(ts.history_update, s, f)[1])
    windows = jax.jit(run)(state, batch)
    np.testing.assert_allclose(windows[1, 7], ts.history(batch[1], 7, H), atol=0)


def test_validation():
    with pytest.raises(ValueError, match="shape"):
        ts.frame_features(np.zeros((60, 40), np.uint8))
    with pytest.raises(ValueError):
        ts.history_init(0)
    with pytest.raises(ValueError, match="shape"):
        ts.history_update(ts.history_init(2), np.zeros(17))
