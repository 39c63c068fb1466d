"""Model selection on validation objects: the loss against scikit-learn, the per-seed pick."""

import numpy as np
import pytest
from sklearn import metrics as skm

from vitacphys_jax import model_selection


def test_validation_loss_matches_sklearn_log_loss_and_mse():
    rng = np.random.default_rng(3)
    m = 50
    mass_p = rng.dirichlet(np.ones(3), m)
    fric_p = rng.dirichlet(np.ones(3), m)
    mass_y, fric_y = rng.integers(0, 3, m), rng.integers(0, 3, m)
    k_true = np.exp(rng.normal(0.5, 1.2, m))
    k_pred = k_true * np.exp(rng.normal(0.0, 0.4, m))
    mu, sigma = 0.3, 1.7

    def z(k):
        return (np.log(k) - mu) / sigma

    expected = (
        skm.log_loss(mass_y, mass_p, labels=[0, 1, 2])
        + skm.log_loss(fric_y, fric_p, labels=[0, 1, 2])
        + skm.mean_squared_error(z(k_true), z(k_pred))
    )
    got = model_selection.validation_loss(mass_p, fric_p, k_pred, mass_y, fric_y, k_true, mu, sigma)
    assert got == pytest.approx(expected, rel=1e-9)


def test_validation_loss_hand_example_and_empty():
    # one window: p(true mass) = 0.5, p(true friction) = 0.25, stiffness off by e^sigma (z off by 1)
    got = model_selection.validation_loss(
        np.array([[0.5, 0.25, 0.25]]),
        np.array([[0.25, 0.5, 0.25]]),
        np.array([np.e**2]),
        np.array([0]),
        np.array([2]),
        np.array([np.e]),
        0.0,
        1.0,
    )
    assert got == pytest.approx(np.log(2) + np.log(4) + 1.0)
    with pytest.raises(ValueError, match="no validation windows"):
        model_selection.validation_loss(
            np.ones((0, 3)) / 3, np.ones((0, 3)) / 3, np.ones(0), [], [], np.ones(0), 0, 1
        )


def test_keep_best_takes_each_seed_from_its_own_side():
    best = {"w": np.zeros((3, 2, 2)), "b": np.zeros(3)}
    current = {"w": np.ones((3, 2, 2)), "b": np.full(3, 5.0)}
    out = model_selection.keep_best(best, current, np.array([True, False, True]))
    np.testing.assert_array_equal(np.asarray(out["w"])[:, 0, 0], [1, 0, 1])
    np.testing.assert_array_equal(np.asarray(out["b"]), [5, 0, 5])
