"""Simulated label measurements: scale, tactile calibration, tilting-plane friction."""

import numpy as np
import pytest

from vitacphys_jax import annotation
from vitacphys_jax.sim import measurement, tactile, tilt_rig

CFG = measurement.MeasurementConfig()


def test_scale_readings_have_the_scale_resolution_and_small_noise():
    rng = np.random.default_rng(0)
    readings = np.array([measurement.scale_readings(rng, 0.1234, CFG) for _ in range(200)])
    assert readings.shape == (200, 5)
    np.testing.assert_allclose(readings * 10, np.round(readings * 10), atol=1e-9)  # 0.1 g steps
    assert abs(readings.mean() - 123.4) < 0.05
    expected = np.sqrt(CFG.scale_sigma_g**2 + (CFG.scale_rel_sigma * 123.4) ** 2 + 0.1**2 / 12)
    assert abs(readings.std() / expected - 1) < 0.15


def test_calibration_recovers_the_sensors_a_and_b():
    tac = tactile.TactileConfig()
    a, b = measurement.calibrate_pads(np.random.default_rng(1), tac, CFG)
    np.testing.assert_allclose(a, tac.calib_a, rtol=0.03)
    np.testing.assert_allclose(b, tac.calib_b, atol=0.04)


@pytest.mark.mjx
def test_tilting_plane_recovers_friction_within_its_noise():
    mu = np.array([0.25, 0.6, 1.0, 1.4])
    trials = measurement.friction_trials(np.random.default_rng(2), mu, CFG)
    assert trials.shape == (4, CFG.n_trials) and np.isfinite(trials).all()
    for m, t in zip(mu, trials):
        mean, std = annotation.trial_stats(t)
        assert std > 0
        assert abs(mean - m) < 2.5 * std + 0.02 * m, (m, t)


@pytest.mark.mjx
def test_critical_angle_is_atan_mu_without_trial_noise():
    mu = np.array([0.3, 0.8, 1.3])
    theta = tilt_rig.critical_angles(mu, np.deg2rad(np.full(3, 8.0)))
    # A breakaway read just after the static limit: within 5% above mu = tan(theta).
    ratio = np.tan(theta) / mu
    assert np.all(ratio > 0.99) and np.all(ratio < 1.05), ratio


def test_bad_configs_are_rejected():
    with pytest.raises(ValueError, match="n_trials"):
        measurement.MeasurementConfig(n_trials=1)
    with pytest.raises(ValueError, match="tilt_rate"):
        measurement.MeasurementConfig(tilt_rate_deg_s=(5.0, 1.0))
    with pytest.raises(ValueError, match="friction and rate"):
        tilt_rig.critical_angles(np.ones(3), np.ones(2))
