"""The hand-written batch-norm gradient against flax's layer, numpy and finite differences."""

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
from jax.test_util import check_grads

from vitacphys_jax import batch_norm


def _layers(dtype):
    kw = {"momentum": 0.9, "epsilon": 1e-5, "dtype": dtype}
    return nn.BatchNorm(use_running_average=False, **kw), batch_norm.BatchNorm(False, **kw)


def test_forward_and_running_statistics_match_numpy():
    rng = np.random.default_rng(0)
    x = rng.normal(2.0, 3.0, size=(4, 5, 6, 7)).astype(np.float32)
    scale, bias = rng.normal(size=7).astype(np.float32), rng.normal(size=7).astype(np.float32)
    layer = batch_norm.BatchNorm(False, momentum=0.9, epsilon=1e-5)
    variables = layer.init(jax.random.key(0), jnp.asarray(x))
    params = {"scale": jnp.asarray(scale), "bias": jnp.asarray(bias)}
    y, updated = layer.apply(
        {**variables, "params": params}, jnp.asarray(x), mutable=["batch_stats"]
    )
    mean, var = x.mean(axis=(0, 1, 2)), x.var(axis=(0, 1, 2))
    np.testing.assert_allclose(y, (x - mean) / np.sqrt(var + 1e-5) * scale + bias, atol=2e-5)
    stats = updated["batch_stats"]
    np.testing.assert_allclose(stats["mean"], 0.1 * mean, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(stats["var"], 0.9 + 0.1 * var, rtol=1e-5)
    # Evaluation mode normalises with the running statistics.
    y_eval = batch_norm.BatchNorm(True, momentum=0.9, epsilon=1e-5).apply(
        {**updated, "params": params}, jnp.asarray(x)
    )
    ra_mean, ra_var = np.asarray(stats["mean"]), np.asarray(stats["var"])
    np.testing.assert_allclose(
        y_eval, (x - ra_mean) / np.sqrt(ra_var + 1e-5) * scale + bias, rtol=1e-5, atol=2e-5
    )


def test_gradients_and_statistics_equal_flax_batch_norm():
    rng = np.random.default_rng(1)
    for dtype, tol in ((jnp.float32, 1e-5), (jnp.bfloat16, 2e-2)):
        x = jnp.asarray(rng.normal(1.0, 2.0, size=(3, 4, 5, 8)), dtype)
        w = jnp.asarray(rng.normal(size=x.shape), jnp.float32)
        ref, new = _layers(dtype)
        variables = ref.init(jax.random.key(0), x)
        assert jax.tree.structure(new.init(jax.random.key(0), x)) == jax.tree.structure(variables)
        params = {"scale": jnp.linspace(0.5, 2.0, 8), "bias": jnp.linspace(-1.0, 1.0, 8)}

        def loss(layer, p, x, variables=variables, dtype=dtype, w=w):
            y, st = layer.apply({**variables, "params": p}, x, mutable=["batch_stats"])
            assert y.dtype == dtype
            return jnp.sum(nn.relu(y).astype(jnp.float32) * w), st

        grad = jax.value_and_grad(loss, argnums=(1, 2), has_aux=True)
        (l0, st0), g0 = grad(ref, params, x)
        (l1, st1), g1 = grad(new, params, x)
        np.testing.assert_allclose(l1, l0, rtol=tol)
        for a, b in zip(jax.tree.leaves((g1, st1)), jax.tree.leaves((g0, st0))):
            a, b = np.asarray(a, np.float32), np.asarray(b, np.float32)
            np.testing.assert_allclose(a, b, rtol=tol, atol=tol * np.abs(b).max())


def test_custom_gradient_of_every_output_matches_finite_differences():
    # All three outputs, including the statistics, whose gradient a model never uses.
    rng = np.random.default_rng(2)
    with jax.enable_x64(True):
        x = jnp.asarray(rng.normal(size=(3, 2, 4)))
        scale, bias = jnp.asarray(rng.normal(size=4)), jnp.asarray(rng.normal(size=4))
        w_y, w_m, w_v = (jnp.asarray(rng.normal(size=s)) for s in ((3, 2, 4), (4,), (4,)))

        def f(x, scale, bias):
            y, mean, var = batch_norm.batch_norm_train(x, scale, bias, 1e-5, jnp.float64)
            return jnp.sum(y * w_y) + jnp.sum(mean * w_m) + jnp.sum(var * w_v)

        check_grads(f, (x, scale, bias), order=1, modes=["rev"], atol=1e-6, rtol=1e-6)
