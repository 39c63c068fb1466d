"""GradNorm against an independent NumPy implementation of Chen et al.'s Algorithm 1.

The toy network: a shared layer f = tanh(x W) and two linear heads y_i = f a_i with MSE losses.
NumPy computes the per-task gradients at W by hand (no autodiff), GradNorm's L_grad gradient in
closed form (sign(G_i - target_i) ||g_i||, the target held constant), its own Adam and the
renormalisation; the network takes SGD steps on sum_i w_i L_i. The JAX side uses autodiff and
vitacphys_jax.gradnorm. Both must agree over several steps.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from vitacphys_jax.gradnorm import gradnorm, per_task_grad_norms

N, D_IN, H = 16, 5, 4
ALPHA, LR_W, LR_NET, STEPS = 1.5, 0.05, 0.1, 8


def _problem():
    rng = np.random.default_rng(0)
    x = rng.normal(size=(N, D_IN))
    t = np.stack([rng.normal(size=N), 3.0 * rng.normal(size=N)])  # task 2 has a larger scale
    w_shared = rng.normal(scale=0.5, size=(D_IN, H))
    heads = rng.normal(size=(2, H))
    return x, t, w_shared, heads


def _numpy_run():
    x, t, w_shared, heads = _problem()
    w = np.ones(2)
    m, v = np.zeros(2), np.zeros(2)
    b1, b2, eps = 0.9, 0.999, 1e-8
    l0 = None
    history = []
    for step in range(1, STEPS + 1):
        f = np.tanh(x @ w_shared)  # (N, H)
        y = f @ heads.T  # (N, 2)
        err = y - t.T
        losses = np.mean(err**2, axis=0)
        # dL_i/dW = x^T [(2/N) err_i a_i^T * (1 - f^2)]
        g_w = np.stack(
            [x.T @ ((2.0 / N) * err[:, [i]] * heads[i][None, :] * (1 - f**2)) for i in range(2)]
        )
        g_heads = np.stack([(2.0 / N) * err[:, i] @ f for i in range(2)])
        if l0 is None:
            l0 = losses.copy()
        norms = np.sqrt(np.sum(g_w.reshape(2, -1) ** 2, axis=1))
        big_g = w * norms
        ratio = losses / l0
        r = ratio / ratio.mean()
        target = big_g.mean() * r**ALPHA
        grad_w = np.sign(big_g - target) * norms
        # the network's step uses the weights before this update
        w_shared = w_shared - LR_NET * (w[0] * g_w[0] + w[1] * g_w[1])
        heads = heads - LR_NET * (w[:, None] * g_heads)
        # GradNorm's own Adam on the weights, then renormalise to sum to 2
        m = b1 * m + (1 - b1) * grad_w
        v = b2 * v + (1 - b2) * grad_w**2
        m_hat, v_hat = m / (1 - b1**step), v / (1 - b2**step)
        w = w - LR_W * m_hat / (np.sqrt(v_hat) + eps)
        w = 2.0 * w / w.sum()
        history.append(w.copy())
    return np.array(history)


def _jax_run(flat: bool):
    x, t, w_shared, heads = (jnp.asarray(a, jnp.float32) for a in _problem())
    transform = gradnorm(2, alpha=ALPHA, learning_rate=LR_W)
    state = transform.init()
    params = {"shared": w_shared, "heads": heads}

    def losses_fn(p):
        y = jnp.tanh(x @ p["shared"]) @ p["heads"].T
        return jnp.mean((y - t.T) ** 2, axis=0)

    history = []
    for _ in range(STEPS):
        losses = losses_fn(params)
        jac = jax.jacrev(losses_fn)(params)  # leaves (2, ...): per-task gradients
        w = state.weights
        grads = jax.tree.map(lambda g, w=w: jnp.tensordot(w, g, axes=1), jac)
        params = jax.tree.map(lambda p, g: p - LR_NET * g, params, grads)
        task_grads = jac["shared"].reshape(2, -1) if flat else {"W": jac["shared"]}
        w, state = transform.update(state, task_grads=task_grads, task_losses=losses)
        np.testing.assert_allclose(w, state.weights)
        history.append(np.asarray(w))
    return np.array(history)


@pytest.mark.parametrize("flat", [False, True])
def test_gradnorm_matches_numpy_algorithm(flat):
    want = _numpy_run()
    got = _jax_run(flat)
    np.testing.assert_allclose(got, want, rtol=2e-4, atol=2e-5)
    # the weights moved (the test is not vacuous) and always sum to the number of tasks
    assert np.abs(want[-1] - 1.0).max() > 0.05
    np.testing.assert_allclose(got.sum(axis=1), 2.0, rtol=1e-6)


def test_per_task_norms_over_a_pytree():
    g = {"a": jnp.array([[3.0, 0.0], [0.0, 1.0]]), "b": jnp.array([[[4.0]], [[0.0]]])}
    np.testing.assert_allclose(per_task_grad_norms(g, 2), [5.0, 1.0])


def test_gradnorm_rejects_bad_inputs():
    with pytest.raises(ValueError, match="num_tasks"):
        gradnorm(1)
    with pytest.raises(ValueError, match="alpha"):
        gradnorm(3, alpha=-1.0)
    transform = gradnorm(3)
    state = transform.init()
    with pytest.raises(ValueError, match="task_losses"):
        transform.update(state, task_grads=jnp.ones((3, 4)), task_losses=jnp.ones(2))
    with pytest.raises(ValueError, match="leading task axis"):
        transform.update(state, task_grads=jnp.ones((2, 4)), task_losses=jnp.ones(3))
    with pytest.raises(TypeError):
        transform.update(state, jnp.ones((3, 4)), jnp.ones(3))  # grads and losses are keyword-only
