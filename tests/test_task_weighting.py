"""Manual and DWA weighting against hand computations of Liu et al.'s formula."""

import jax.numpy as jnp
import numpy as np
import pytest

from vitacphys_jax.config import train_preset
from vitacphys_jax.task_weighting import dwa, make_weighting, manual


def test_manual_weights_are_fixed():
    transform = manual(3, [1.0, 2.0, 0.5])
    state = transform.init()
    for losses in ([1.0, 2.0, 3.0], [9.0, 0.1, 4.0]):
        w, state = transform.update(state, task_grads=None, task_losses=jnp.asarray(losses))
        np.testing.assert_array_equal(w, [1.0, 2.0, 0.5])
    with pytest.raises(ValueError, match="non-negative"):
        manual(3, [1.0, -1.0, 1.0])


def test_dwa_uses_the_last_two_epoch_averages():
    steps_per_epoch, temp = 3, 2.0
    rng = np.random.default_rng(0)
    losses = rng.uniform(0.5, 2.0, size=(5, steps_per_epoch, 3))  # (epoch, step, task)
    transform = dwa(3, steps_per_epoch, temp)
    state = transform.init()
    averages = losses.mean(axis=1)
    for epoch in range(5):
        # weights in use during this epoch
        if epoch < 2:
            want = np.ones(3)
        else:
            r = averages[epoch - 1] / averages[epoch - 2]
            e = np.exp(r / temp)
            want = 3 * e / e.sum()
        for step in range(steps_per_epoch):
            np.testing.assert_allclose(state.weights, want, rtol=1e-6)
            _, state = transform.update(state, task_losses=jnp.asarray(losses[epoch, step]))
    np.testing.assert_allclose(np.sum(state.weights), 3.0, rtol=1e-6)
    assert not np.allclose(state.weights, 1.0)


def test_make_weighting_picks_the_configured_transform():
    assert make_weighting(train_preset("paper"), 3).init().weights.shape == (3,)
    with pytest.raises(ValueError, match="steps_per_epoch"):
        make_weighting(train_preset("paper", task_weighting="dwa"), 3)
    state = make_weighting(train_preset("paper", task_weighting="dwa"), 3, 10).init()
    np.testing.assert_array_equal(state.weights, np.ones(3))
