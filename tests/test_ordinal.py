"""Ordinal head maths against hand-worked numbers and an independent NumPy formula."""

import jax
import jax.numpy as jnp
import numpy as np
import optax

from vitacphys_jax import ordinal


def _np_probs(eta, theta, scale):
    sig = lambda x: 1.0 / (1.0 + np.exp(-x))
    p0 = sig(scale * (theta[0] - eta))
    p1 = sig(scale * (theta[1] - eta)) - p0
    return np.stack([p0, p1, 1.0 - sig(scale * (theta[1] - eta))], axis=-1)


def test_class_probs_match_numpy_and_sum_to_one():
    rng = np.random.default_rng(0)
    eta = rng.normal(0, 0.5, size=64).astype(np.float32)
    theta = np.sort(rng.normal(0, 0.3, size=2)).astype(np.float32)
    probs = np.asarray(ordinal.class_probs(jnp.asarray(eta), jnp.asarray(theta), 15.0))
    assert probs.shape == (64, 3)
    np.testing.assert_allclose(probs, _np_probs(eta.astype(np.float64), theta, 15.0), atol=2e-6)
    np.testing.assert_allclose(probs.sum(axis=1), 1.0, atol=1e-5)
    assert np.all(probs >= 0)


def test_nll_hand_worked():
    # scale 15, cutpoints (-0.1, 0.1):
    #   eta = 0.0: 15 (theta - eta) = (-1.5, 1.5); sigmoid(1.5) = 0.8175744762
    #     pi = (0.1824255238, 0.6351489524, 0.1824255238); label 1: -ln 0.6351489524 = 0.4538957369
    #   eta = 0.2: (-4.5, -1.5); pi(2) = 1 - sigmoid(-1.5) = 0.8175744762; -ln = 0.2014132780
    #   eta = -0.3: (3.0, 6.0); pi(0) = sigmoid(3) = 0.9525741268; -ln = 0.0485873516
    cut = jnp.array([-0.1, 0.1])
    scores = jnp.array([0.0, 0.2, -0.3])
    labels = jnp.array([1, 2, 0])
    per_window = [0.4538957369, 0.2014132780, 0.0485873516]
    np.testing.assert_allclose(
        ordinal.class_probs(scores[:1], cut)[0],
        [0.1824255238, 0.6351489524, 0.1824255238],
        rtol=1e-5,
    )
    np.testing.assert_allclose(ordinal.nll(scores, cut, labels), np.mean(per_window), rtol=1e-5)
    # Weighted: weight 0 drops the window, the rest are a weighted mean.
    w = jnp.array([2.0, 0.0, 1.0])
    want = (2 * per_window[0] + per_window[2]) / 3
    np.testing.assert_allclose(ordinal.nll(scores, cut, labels, weights=w), want, rtol=1e-5)


def test_nll_is_finite_far_in_the_tails():
    # eta = 10, cutpoints (-0.5, 0.3), label 0:
    # -log sigmoid(15 (-0.5 - 10)) = 157.5 + log1p(e^-157.5)
    # (a naive float32 sigmoid underflows to 0 and gives inf).
    cut = jnp.array([-0.5, 0.3])
    np.testing.assert_allclose(
        ordinal.nll(jnp.array([10.0]), cut, jnp.array([0])), 157.5, rtol=1e-6
    )
    # Middle class far away: log pi(1) = log(sigmoid(b) - sigmoid(a)) stays finite.
    val = ordinal.nll(jnp.array([-10.0]), cut, jnp.array([1]))
    # a = 15 (-0.5 + 10) = 142.5, b = 15 (0.3 + 10) = 154.5:
    # pi(1) = sigmoid(b) sigmoid(-a) (1 - e^(a - b)), so -log pi(1) = 142.5 - log1p(-e^-12) + ~0.
    assert np.isfinite(val) and abs(float(val) - (142.5 - np.log1p(-np.exp(-12.0)))) < 1e-3


def test_decode_follows_the_case_split():
    cut = jnp.array([-0.2, 0.4])
    scores = jnp.array([-1.0, -0.2, 0.0, 0.39, 0.4, 3.0])
    np.testing.assert_array_equal(ordinal.decode(scores, cut), [0, 1, 1, 1, 2, 2])


def test_cutpoints_stay_ordered_under_adversarial_updates():
    """Gradient steps that pull theta_1 below theta_0, with a huge learning rate, never swap
    them."""
    module = ordinal.Cutpoints()
    params = module.init(jax.random.key(0))
    np.testing.assert_allclose(module.apply(params), [-0.1, 0.1], atol=1e-6)

    def loss(p):
        c = module.apply(p)
        return c[1] - c[0]  # minimised by collapsing / crossing the cutpoints

    opt = optax.sgd(50.0)
    state = opt.init(params)

    @jax.jit
    def step(params, state, jump):
        updates, state = opt.update(jax.grad(loss)(params), state)
        params = optax.apply_updates(params, updates)
        # plus an arbitrary random jump of both raw parameters
        return jax.tree.map(lambda x, j: x + j, params, jump), state

    rng = np.random.default_rng(1)
    for _ in range(200):
        jump = jax.tree.map(lambda x: np.float32(rng.normal(0, 20.0)), params)
        params, state = step(params, state, jump)
        c = np.asarray(module.apply(params))
        assert c[0] < c[1], c
    nll = ordinal.nll(jnp.array([float(c.mean())]), jnp.asarray(c), jnp.array([1]))
    assert np.isfinite(nll)


def test_ce_nll_matches_numpy_log_softmax():
    rng = np.random.default_rng(2)
    logits = rng.normal(size=(10, 3)).astype(np.float32)
    labels = rng.integers(0, 3, size=10)
    log_p = logits - np.log(np.exp(logits).sum(axis=1, keepdims=True))
    want = -np.mean(log_p[np.arange(10), labels])
    np.testing.assert_allclose(
        ordinal.ce_nll(jnp.asarray(logits), jnp.asarray(labels)), want, rtol=1e-5
    )
