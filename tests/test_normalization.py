"""Stiffness log-standardisation: fitted per object, inverted exactly."""

import jax.numpy as jnp
import numpy as np
import pytest

from vitacphys_jax.normalization import (
    denormalize,
    fit_stiffness_normalizer,
    normalize,
    stack_normalizers,
)


def test_fit_counts_each_object_once():
    # object a has 3 windows, b 1, c 2: the fit must equal one over (a, b, c)
    k = np.array([2.0, 2.0, 2.0, 0.5, 8.0, 8.0])
    ids = np.array(["a", "a", "a", "b", "c", "c"])
    norm = fit_stiffness_normalizer(k, ids)
    logs = np.log([2.0, 0.5, 8.0])
    np.testing.assert_allclose(norm.mu, logs.mean(), rtol=1e-6)
    np.testing.assert_allclose(norm.sigma, logs.std(), rtol=1e-6)
    # per-window fit would differ (a weighs three times)
    assert not np.isclose(float(norm.mu), np.log(k).mean())


def test_round_trip_and_standardisation():
    rng = np.random.default_rng(0)
    k = np.exp(rng.normal(0.3, 0.8, size=50))
    norm = fit_stiffness_normalizer(k)
    z = np.asarray(normalize(norm, jnp.asarray(k, jnp.float32)))
    np.testing.assert_allclose(z.mean(), 0.0, atol=1e-5)
    np.testing.assert_allclose(z.std(), 1.0, rtol=1e-5)
    np.testing.assert_allclose(denormalize(norm, jnp.asarray(z)), k, rtol=1e-5)


def test_bad_values_and_stacking():
    with pytest.raises(ValueError, match="> 0"):
        fit_stiffness_normalizer(np.array([1.0, 0.0]))
    with pytest.raises(ValueError, match="no training"):
        fit_stiffness_normalizer(np.array([]))
    single = fit_stiffness_normalizer(np.array([3.0, 3.0]))
    assert float(single.sigma) == 1.0 and np.isclose(float(single.mu), np.log(3.0))
    stacked = stack_normalizers([single, fit_stiffness_normalizer(np.array([1.0, 4.0]))])
    assert stacked.mu.shape == (2,) and stacked.sigma.shape == (2,)
