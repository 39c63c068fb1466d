"""Measurement protocols against independent computations and synthetic signals with known truth."""

import math
import statistics

import numpy as np
import pytest
from scipy import stats

from vitacphys_jax import annotation as A


def test_mean_active_reading_matches_a_loop():
    rng = np.random.default_rng(0)
    maps = rng.integers(0, 256, (4, 3, 60, 40), dtype=np.uint8)
    maps[maps < 180] = 0
    maps[1, 2] = 0  # no active taxel at all
    s = A.mean_active_reading(maps)
    assert s.shape == (4, 3)
    for i in range(4):
        for j in range(3):
            active = [int(v) for v in maps[i, j].ravel() if v > 0]
            want = sum(active) / len(active) / 255 if active else 0.0
            assert s[i, j] == pytest.approx(want, rel=1e-12)
    assert s[1, 2] == 0.0
    assert A.mean_active_reading(np.full((60, 40), 255, np.uint8)) == 1.0
    with pytest.raises(ValueError, match="uint8"):
        A.mean_active_reading(np.zeros((60, 40), np.float32))


def test_calibration_recovers_known_line():
    rng = np.random.default_rng(1)
    s = rng.uniform(0.05, 0.9, 40)
    f = 12.5 * s - 0.3 + rng.normal(0, 0.05, s.size)
    a, b = A.fit_tactile_calibration(s, f)
    a_ref, b_ref = np.polyfit(s, f, 1)
    assert a == pytest.approx(a_ref, rel=1e-10) and b == pytest.approx(b_ref, abs=1e-10)
    assert a == pytest.approx(12.5, rel=0.02) and b == pytest.approx(-0.3, abs=0.05)
    np.testing.assert_allclose(A.apply_calibration([0.0, 1.0], a, b), [b, a + b])
    with pytest.raises(ValueError, match="two distinct"):
        A.fit_tactile_calibration([0.5, 0.5], [1.0, 2.0])


def test_butterworth_is_zero_phase_with_half_power_squared_at_cutoff():
    fs, cutoff = 300.0, 10.0
    t = np.arange(0, 20, 1 / fs)
    at_cutoff = A.butterworth_zero_phase(np.sin(2 * np.pi * cutoff * t), fs, cutoff)
    # single pass -3 dB (gain 1/sqrt 2); forward + backward squares it: gain 1/2, no phase shift
    middle = slice(t.size // 4, 3 * t.size // 4)
    gain = np.sqrt(2 * np.mean(at_cutoff[middle] ** 2))
    assert gain == pytest.approx(0.5, abs=0.01)
    slow = np.sin(2 * np.pi * 1.0 * t)
    filtered = A.butterworth_zero_phase(slow, fs, cutoff)
    lags = np.arange(-20, 21)
    xcorr = [np.dot(filtered[middle], np.roll(slow, k)[middle]) for k in lags]
    assert lags[int(np.argmax(xcorr))] == 0
    fast = A.butterworth_zero_phase(np.sin(2 * np.pi * 60.0 * t), fs, cutoff)
    assert np.abs(fast[middle]).max() < 1e-4
    with pytest.raises(ValueError, match="cutoff_hz"):
        A.butterworth_zero_phase(slow, fs, 200.0)
    with pytest.raises(ValueError, match="samples"):
        A.butterworth_zero_phase(slow[:10], fs, cutoff)


def test_stable_loading_interval_hand_worked():
    # rises 0, 1, ..., 10 (peak at index 10) then unloads; offset 5 N must not matter
    force = np.concatenate([np.arange(11.0), np.arange(9.0, -1.0, -1.0)]) + 5.0
    interval = A.stable_loading_interval(force, 0.2, 0.8)
    assert (interval.start, interval.stop) == (2, 9)  # levels 0.2 .. 0.8 on the rising side only
    with pytest.raises(ValueError, match="loading"):
        A.stable_loading_interval(np.full(10, 3.0))


def test_stiffness_slope_matches_linregress():
    rng = np.random.default_rng(2)
    x = rng.uniform(0, 3, 50)
    f = 2.2 * x + rng.normal(0, 0.1, 50)
    assert A.stiffness_slope(x, f) == pytest.approx(stats.linregress(x, f).slope, rel=1e-12)
    assert A.stiffness_slope([0.0, 1.0, 2.0], [1.0, 3.0, 5.0]) == pytest.approx(2.0)


@pytest.mark.parametrize("k_true", [0.3, 2.0, 15.0])
def test_measure_stiffness_recovers_slope_despite_transient_and_hysteresis(k_true):
    rng = np.random.default_rng(int(k_true * 10))
    fs = 300.0
    t = np.arange(0, 2.0, 1 / fs)
    loading = t < 1.2
    x = np.where(loading, 3.0 * t / 1.2, 3.0 * (1 - (t - 1.2) / 0.8))  # mm, load then unload
    force = np.where(loading, k_true * x, 0.6 * k_true * x + 0.4 * k_true * 3.0 * (x / 3.0) ** 3)
    force = force + 0.8 * k_true * np.exp(-t / 0.02) * (t < 0.1)  # contact transient at touch-down
    force = force + rng.normal(0, 0.01 * k_true * 3.0, t.size)
    x = x + rng.normal(0, 0.005, t.size)
    k = A.measure_stiffness(force, x, fs, cutoff_hz=10.0)
    assert k == pytest.approx(k_true, rel=0.03)


def test_friction_from_angle_and_trial_stats():
    assert A.friction_from_angle(math.pi / 4) == pytest.approx(1.0)
    np.testing.assert_allclose(A.friction_from_angle(np.arctan([0.3, 0.6, 1.2])), [0.3, 0.6, 1.2])
    with pytest.raises(ValueError, match="pi/2"):
        A.friction_from_angle(math.pi / 2)
    rng = np.random.default_rng(3)
    mu_true = 0.7
    angles = np.arctan(mu_true) + rng.normal(0, np.deg2rad(0.3), 5)
    mean, std = A.trial_stats(A.friction_from_angle(angles))
    values = list(np.tan(angles))
    assert mean == pytest.approx(statistics.fmean(values)) and std == pytest.approx(
        statistics.stdev(values)
    )
    assert mean == pytest.approx(mu_true, abs=0.02)
    with pytest.raises(ValueError, match="2 trials"):
        A.trial_stats([1.0])
