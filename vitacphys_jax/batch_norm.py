"""Batch normalisation with a hand-written backward pass (a GPU speed setting).

The same layer as `flax.linen.BatchNorm(momentum, epsilon, dtype)` over every axis but the last:
the same parameters (`scale`, `bias`) and running statistics (`mean`, `var`), statistics in
float32 with the fast variance E[x^2] - E[x]^2, the output in `dtype`. Only the training-mode
gradient is written out instead of differentiated through the statistics: with
x_hat = (x - mean) / sigma and upstream gradient g over M = N*H*W positions,

    d bias  = sum g,      d scale = sum g * x_hat,
    d x     = scale / sigma * (g - d bias / M - x_hat * d scale / M),

which needs the two sums in one pass over (g, x) and then one elementwise pass. Automatic
differentiation of the forward pass reaches the same values through the mean and variance
separately, with more reductions over the activation. Measured on one H100 (BENCHMARKS.md), the
paper preset's step does the same GPU work either way but is 20% slower back to back with this
layer (as slow as with XLA's CUDA graphs turned off), so the setting is off by default.
"""

from __future__ import annotations

import functools
from typing import Any

import flax.linen as nn
import jax
import jax.numpy as jnp


def _channels(v_C: jax.Array, ndim: int) -> jax.Array:
    """(C,) -> (1, ..., 1, C) with `ndim` axes, for explicit broadcasting over the last axis."""
    return v_C.reshape((1,) * (ndim - 1) + v_C.shape)


def _stats(x_f32: jax.Array) -> tuple[jax.Array, jax.Array]:
    axes = tuple(range(x_f32.ndim - 1))
    mean = jnp.mean(x_f32, axes)
    # E[x^2] - E[x]^2 can round below zero (flax clips it the same way).
    var = jnp.maximum(0.0, jnp.mean(jnp.square(x_f32), axes) - jnp.square(mean))
    return mean, var


@functools.partial(jax.custom_vjp, nondiff_argnums=(3, 4))
def batch_norm_train(
    x: jax.Array, scale_C: jax.Array, bias_C: jax.Array, epsilon: float, out_dtype: Any
) -> tuple[jax.Array, jax.Array, jax.Array]:
    """Normalise `x` (..., C) with its own statistics over every axis but the last.

    Returns (y in `out_dtype` with x's shape, batch mean (C,), biased batch variance (C,)), the
    statistics in float32. The gradient with respect to the statistics outputs is the exact one
    (they feed only the running averages in a model, where it is zero).
    """
    y, mean, var, _ = _forward(x, scale_C, bias_C, epsilon, out_dtype)
    return y, mean, var


def _stat_dtype(x: jax.Array):
    # At least float32, as flax's statistics (float64 input stays float64).
    return jnp.promote_types(x.dtype, jnp.float32)


def _normalize(x, mean_C, inv_sigma_C, scale_C, bias_C, out_dtype):
    """(x - mean) / sigma * scale + bias over the last axis, computed in the statistics' dtype."""
    n = x.ndim
    y = (x.astype(_stat_dtype(x)) - _channels(mean_C, n)) * _channels(inv_sigma_C * scale_C, n)
    return (y + _channels(bias_C, n)).astype(out_dtype)


def _forward(x, scale_C, bias_C, epsilon, out_dtype):
    mean, var = _stats(x.astype(_stat_dtype(x)))
    inv_sigma = jax.lax.rsqrt(var + epsilon)
    return _normalize(x, mean, inv_sigma, scale_C, bias_C, out_dtype), mean, var, inv_sigma


def _fwd(x, scale_C, bias_C, epsilon, out_dtype):
    y, mean, var, inv_sigma = _forward(x, scale_C, bias_C, epsilon, out_dtype)
    return (y, mean, var), (x, scale_C, mean, inv_sigma)


def _bwd(epsilon, out_dtype, residuals, cotangents):
    del epsilon, out_dtype
    x, scale_C, mean, inv_sigma = residuals
    g_y, g_mean, g_var = cotangents
    axes = tuple(range(x.ndim - 1))
    n, m = x.ndim, x.size // x.shape[-1]
    centred = x.astype(_stat_dtype(x)) - _channels(mean, n)
    x_hat = centred * _channels(inv_sigma, n)
    g = g_y.astype(_stat_dtype(x))
    d_bias = jnp.sum(g, axes)
    d_scale = jnp.sum(g * x_hat, axes)
    d_x = _channels(scale_C * inv_sigma, n) * (
        g - _channels(d_bias / m, n) - x_hat * _channels(d_scale / m, n)
    )
    # The statistics outputs: d mean / d x = 1/M, d var / d x = 2 (x - mean) / M.
    d_x = d_x + _channels(g_mean / m, n) + centred * _channels(2.0 * g_var / m, n)
    return d_x.astype(x.dtype), d_scale.astype(scale_C.dtype), d_bias.astype(scale_C.dtype)


batch_norm_train.defvjp(_fwd, _bwd)


class BatchNorm(nn.Module):
    """`flax.linen.BatchNorm` over all axes but the last, with `batch_norm_train`'s gradient.

    (..., C) -> (..., C) in `dtype`. Parameters and statistics have flax's names and shapes, so
    checkpoints are interchangeable with the plain layer's.
    """

    use_running_average: bool
    momentum: float = 0.99
    epsilon: float = 1e-5
    dtype: Any = jnp.float32
    scale_init: Any = nn.initializers.ones
    bias_init: Any = nn.initializers.zeros

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        c = x.shape[-1]
        ra_mean = self.variable("batch_stats", "mean", jnp.zeros, (c,), jnp.float32)
        ra_var = self.variable("batch_stats", "var", jnp.ones, (c,), jnp.float32)
        scale = self.param("scale", self.scale_init, (c,), jnp.float32)
        bias = self.param("bias", self.bias_init, (c,), jnp.float32)
        if self.use_running_average:
            inv_sigma = jax.lax.rsqrt(ra_var.value + self.epsilon)
            return _normalize(x, ra_mean.value, inv_sigma, scale, bias, self.dtype)
        y, mean, var = batch_norm_train(x, scale, bias, self.epsilon, self.dtype)
        if not self.is_initializing():
            ra_mean.value = self.momentum * ra_mean.value + (1 - self.momentum) * mean
            ra_var.value = self.momentum * ra_var.value + (1 - self.momentum) * var
        return y
