"""Measurement protocols that turn raw readings into labels (paper: "Data Annotation").

Pure NumPy/SciPy, shared by the annotation CLI for real recordings and by the simulator's
simulated measurements, so that both produce labels the same way:

- tactile calibration: per fingertip, S = mean active-taxel 8-bit reading / 255, and known loads
  fit F = a S + b in newtons;
- stiffness: zero-phase 4th-order Butterworth on force and displacement, the stable loading
  interval before the force peak, k = least-squares slope in N/mm;
- friction: mu_s = tan(theta) at the critical sliding angle on silicone;
- every property: mean and sample standard deviation (ddof=1) over repeated trials.
"""

from __future__ import annotations

import math

import numpy as np
from scipy import signal


def mean_active_reading(tactile_map_uint8) -> np.ndarray | float:
    """S: mean of the active (> 0) taxels of an 8-bit map divided by 255; 0.0 when none is active.

    Args:
      tactile_map_uint8: `(..., H, W)` uint8 pressure map(s), one fingertip per map.
    Returns:
      `(...)` float64 (a Python float for a single map).
    """
    map_xHW = np.asarray(tactile_map_uint8)
    if map_xHW.ndim < 2:
        raise ValueError(f"tactile map must be (..., H, W), got shape {map_xHW.shape}")
    if map_xHW.dtype != np.uint8:
        raise ValueError(f"tactile map must be uint8 8-bit readings, got dtype {map_xHW.dtype}")
    values_xN = map_xHW.reshape(*map_xHW.shape[:-2], -1).astype(np.float64)
    active_xN = values_xN > 0
    count_x = active_xN.sum(axis=-1)
    total_x = values_xN.sum(axis=-1)
    s_x = np.where(count_x > 0, total_x / np.maximum(count_x, 1) / 255.0, 0.0)
    return float(s_x) if s_x.ndim == 0 else s_x


def fit_tactile_calibration(S, F) -> tuple[float, float]:
    """Least-squares fit of F = a S + b from known loads.

    Args:
      S: `(N,)` normalised readings. F: `(N,)` known loads in newtons.
    Returns:
      (a, b) in newtons per unit reading and newtons.
    """
    s_N = np.asarray(S, dtype=np.float64).ravel()
    f_N = np.asarray(F, dtype=np.float64).ravel()
    if s_N.shape != f_N.shape:
        raise ValueError(f"S has {s_N.size} values but F has {f_N.size}")
    if s_N.size < 2 or np.ptp(s_N) == 0:
        raise ValueError("calibration needs at least two distinct readings S")
    if not (np.all(np.isfinite(s_N)) and np.all(np.isfinite(f_N))):
        raise ValueError("calibration readings or loads contain NaN or inf")
    a = stiffness_slope(s_N, f_N)
    b = float(f_N.mean() - a * s_N.mean())
    return a, b


def apply_calibration(S, a: float, b: float) -> np.ndarray:
    """Normal force in newtons from normalised readings: F = a S + b (any shape)."""
    return a * np.asarray(S, dtype=np.float64) + b


def butterworth_zero_phase(
    x, fs_hz: float, cutoff_hz: float, order: int = 4, axis: int = -1
) -> np.ndarray:
    """Low-pass Butterworth of the given order applied forward and backward (no phase lag).

    The design order is `order`; running it twice squares the magnitude response, which is the
    usual meaning of "4th-order zero-phase Butterworth" in motion-capture and force processing.

    Args:
      x: `(..., N)` signal (filtered along `axis`). fs_hz: sample rate. cutoff_hz: -3 dB point of
        the single pass, 0 < cutoff < fs/2.
    """
    x_xN = np.asarray(x, dtype=np.float64)
    if not (fs_hz > 0 and 0 < cutoff_hz < fs_hz / 2):
        raise ValueError(f"cutoff_hz={cutoff_hz} must lie in (0, fs_hz/2) with fs_hz={fs_hz}")
    if order < 1:
        raise ValueError(f"order={order} must be >= 1")
    sos = signal.butter(order, cutoff_hz, btype="low", fs=fs_hz, output="sos")
    # sosfiltfilt pads by reflection; scipy's default pad length for this design:
    padlen = 3 * (2 * len(sos) + 1 - min((sos[:, 2] == 0).sum(), (sos[:, 5] == 0).sum()))
    if x_xN.shape[axis] <= padlen:
        raise ValueError(
            f"signal has {x_xN.shape[axis]} samples; an order-{order} zero-phase filter needs more "
            f"than {padlen}"
        )
    return signal.sosfiltfilt(sos, x_xN, axis=axis)


def stable_loading_interval(force, lo: float = 0.2, hi: float = 0.8) -> slice:
    """The stable loading phase: the last rise before the force peak from `lo` to `hi` of it.

    Fractions are of the rise above the pre-peak minimum (so a calibration offset does not move the
    interval). Starting at `lo` excludes the contact transient; ending at `hi` before the peak
    excludes the approach to the peak and the unloading (hysteresis) branch after it.

    Args:
      force: `(N,)` force samples (filtered).
    Returns:
      slice(start, stop) with lo <= (F - F_min)/(F_peak - F_min) <= hi on force[start:stop].
    """
    f_N = np.asarray(force, dtype=np.float64).ravel()
    if not 0 <= lo < hi <= 1:
        raise ValueError(f"need 0 <= lo < hi <= 1, got lo={lo}, hi={hi}")
    if f_N.size < 3 or not np.all(np.isfinite(f_N)):
        raise ValueError("force must have at least 3 finite samples")
    peak = int(np.argmax(f_N))
    base = float(f_N[: peak + 1].min())
    rise = float(f_N[peak]) - base
    if rise <= 0:
        raise ValueError("force never rises above its starting level: no loading phase")
    level_N = (f_N[: peak + 1] - base) / rise
    below = np.flatnonzero(level_N < lo)
    start = int(below[-1]) + 1 if below.size else 0
    above = np.flatnonzero(level_N[start:] > hi)
    stop = start + int(above[0]) if above.size else peak + 1
    if stop - start < 3:
        raise ValueError(
            f"stable loading interval has {stop - start} samples (< 3) "
            f"between {lo:.0%} and {hi:.0%} "
            "of the peak; sample faster or load more slowly"
        )
    return slice(start, stop)


def stiffness_slope(x_mm, F_n) -> float:
    """k = sum((x - x̄)(F - F̄)) / sum((x - x̄)^2): the least-squares slope of F against x (N/mm)."""
    x_N = np.asarray(x_mm, dtype=np.float64).ravel()
    f_N = np.asarray(F_n, dtype=np.float64).ravel()
    if x_N.shape != f_N.shape:
        raise ValueError(f"x has {x_N.size} samples but F has {f_N.size}")
    dx_N = x_N - x_N.mean()
    sxx = float(np.dot(dx_N, dx_N))
    if x_N.size < 2 or sxx == 0:
        raise ValueError("stiffness slope needs at least two distinct displacements")
    return float(np.dot(dx_N, f_N - f_N.mean()) / sxx)


def measure_stiffness(
    force_n,
    displacement_mm,
    fs_hz: float,
    cutoff_hz: float = 10.0,
    order: int = 4,
    lo: float = 0.2,
    hi: float = 0.8,
) -> float:
    """Operational stiffness of one pinch trial in N/mm.

    Filters force and displacement (zero-phase Butterworth), selects the stable loading interval
    on the filtered force, and fits the least-squares slope of force against displacement there.

    Args:
      force_n: `(N,)` summed thumb + index calibrated normal force in newtons.
      displacement_mm: `(N,)` compression, i.e. decrease of the thumb-index separation along the
        contact normal, in mm (increasing while loading).
      fs_hz: sample rate of both signals. cutoff_hz, order: the filter. lo, hi: interval fractions.

    Raises ValueError where the fitted slope is not positive (the trial measured nothing).
    """
    f_N = np.asarray(force_n, dtype=np.float64).ravel()
    x_N = np.asarray(displacement_mm, dtype=np.float64).ravel()
    if f_N.shape != x_N.shape:
        raise ValueError(f"force has {f_N.size} samples but displacement has {x_N.size}")
    if not (np.all(np.isfinite(f_N)) and np.all(np.isfinite(x_N))):
        raise ValueError("force or displacement contains NaN or inf")
    f_filt_N = butterworth_zero_phase(f_N, fs_hz, cutoff_hz, order)
    x_filt_N = butterworth_zero_phase(x_N, fs_hz, cutoff_hz, order)
    interval = stable_loading_interval(f_filt_N, lo, hi)
    k = stiffness_slope(x_filt_N[interval], f_filt_N[interval])
    if not k > 0:
        # On a stiff object the compression can be as small as the marker noise; a slope that is
        # not positive is then noise, not a measurement, and the trial has to be repeated.
        raise ValueError(
            f"stiffness slope {k:.4g} N/mm is not positive: the force does not rise with the "
            "compression over the loading interval (displacement noise larger than the "
            "compression?); repeat the trial"
        )
    return k


def friction_from_angle(theta_rad) -> np.ndarray | float:
    """Static friction coefficient mu_s = tan(theta) from the critical sliding angle (radians)."""
    theta = np.asarray(theta_rad, dtype=np.float64)
    if not np.all(np.isfinite(theta)) or np.any(theta < 0) or np.any(theta >= math.pi / 2):
        raise ValueError(f"critical angle must lie in [0, pi/2) radians, got {theta_rad!r}")
    mu = np.tan(theta)
    return float(mu) if mu.ndim == 0 else mu


def trial_stats(values) -> tuple[float, float]:
    """(mean, sample standard deviation, ddof=1) of repeated trials; needs >= 2 finite values."""
    v_N = np.asarray(values, dtype=np.float64).ravel()
    if v_N.size < 2:
        raise ValueError(f"need at least 2 trials for a sample std, got {v_N.size}")
    if not np.all(np.isfinite(v_N)):
        raise ValueError(f"trial values contain NaN or inf: {v_N.tolist()}")
    return float(v_N.mean()), float(v_N.std(ddof=1))
