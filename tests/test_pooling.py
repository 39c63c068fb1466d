"""The GPU forms of the max pool against flax's pooling and a numpy loop over windows (ties)."""

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from vitacphys_jax import encoders, pooling


def _numpy_pool_and_grad(x, g):
    """Max over each 3x3 stride-2 window (padding 1); the gradient split evenly over ties."""
    n, h, w, c = x.shape
    ho, wo = (h - 1) // 2 + 1, (w - 1) // 2 + 1
    y = np.zeros((n, ho, wo, c), x.dtype)
    dx = np.zeros(x.shape, np.float64)
    for j in range(ho):
        for k in range(wo):
            r0, r1 = max(2 * j - 1, 0), min(2 * j + 2, h)
            c0, c1 = max(2 * k - 1, 0), min(2 * k + 2, w)
            win = x[:, r0:r1, c0:c1]
            top = win.max(axis=(1, 2), keepdims=True)
            y[:, j, k] = top[:, 0, 0]
            hit = win == top
            share = g[:, j, k][:, None, None] / hit.sum(axis=(1, 2), keepdims=True)
            dx[:, r0:r1, c0:c1] += hit * share
    return y, dx


def test_values_and_even_tie_gradient_match_a_numpy_loop():
    rng = np.random.default_rng(0)
    for shape in [(2, 9, 10, 3), (1, 8, 5, 2), (1, 1, 2, 1)]:
        # Small integers: many windows have tied maxima.
        x = rng.integers(-2, 3, size=shape).astype(np.float32)
        out = (shape[0], (shape[1] - 1) // 2 + 1, (shape[2] - 1) // 2 + 1, shape[3])
        g = rng.normal(size=out)
        y_np, dx_np = _numpy_pool_and_grad(x, g)
        y, vjp = jax.vjp(pooling.max_pool_3x3_s2, jnp.asarray(x))
        np.testing.assert_array_equal(y, y_np)
        np.testing.assert_allclose(vjp(jnp.asarray(g, jnp.float32))[0], dx_np, rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize("form", ["slices", "blocks"])  # the GPU forms of the ResNets' pool
def test_pool_forms_match_flax_values_and_gradients_without_ties(form):
    rng = np.random.default_rng(1)
    for shape in [(2, 45, 80, 3), (1, 90, 20, 2), (1, 8, 9, 1)]:
        x = jnp.asarray(rng.normal(size=shape), jnp.float32)  # continuous values: no ties

        def ref(v):
            return nn.max_pool(nn.relu(v), (3, 3), (2, 2), padding=((1, 1), (1, 1)))

        np.testing.assert_array_equal(encoders.relu_max_pool(x, form), ref(x))
        w = jnp.asarray(rng.normal(size=ref(x).shape), jnp.float32)
        g_ref = jax.grad(lambda v, w=w: jnp.sum(ref(v) * w))(x)
        g = jax.grad(lambda v, w=w: jnp.sum(encoders.relu_max_pool(v, form) * w))(x)
        np.testing.assert_allclose(g, g_ref, rtol=1e-6, atol=1e-6)


def test_bfloat16_input_keeps_its_dtype():
    x = jnp.asarray(np.random.default_rng(2).normal(size=(1, 6, 7, 2)), jnp.bfloat16)
    y, vjp = jax.vjp(pooling.max_pool_3x3_s2, x)
    assert y.dtype == jnp.bfloat16 and y.shape == (1, 3, 4, 2)
    assert vjp(jnp.ones_like(y))[0].dtype == jnp.bfloat16
