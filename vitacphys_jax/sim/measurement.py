"""Labels by simulated measurement: the paper's three protocols, run in the lab with their noise.

- Mass: five readings of a 0.1 g-resolution scale (placement and drift noise).
- Tactile calibration: known loads pressed on each pad with a flat round indenter; F = a S + b
  fitted per pad with `annotation.fit_tactile_calibration` (the same code as for a real glove).
- Stiffness: quasi-static thumb-index pinches (the lab's `pinch` protocol); force = calibrated
  tactile readings of thumb + index, displacement = decrease of the thumb-index separation along
  the pinch axis from motion-capture markers on the fingertips (with marker noise); slope over
  the stable loading interval after a 4th-order zero-phase Butterworth, by
  `annotation.measure_stiffness`. Contact compliance is in series, so this operational stiffness
  reads lower than the object's own spring, as in the paper.
- Friction: critical sliding angle on the tilting silicone rig (`tilt_rig.py`), mu = tan(theta)
  by `annotation.friction_from_angle`; trials differ in tilt rate, in the contact's condition
  (a few percent) and in the angle reading.

Every property: mean and sample standard deviation over the trials (`annotation.trial_stats`).
NumPy in, NumPy out; randomness from an explicit `np.random.Generator`.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from vitacphys_jax import annotation
from vitacphys_jax.sim import hand as hand_lib
from vitacphys_jax.sim import tactile as tactile_lib
from vitacphys_jax.sim import tilt_rig, world


@dataclasses.dataclass(frozen=True)
class MeasurementConfig:
    """Noise and settings of the three protocols (see the module docstring)."""

    n_trials: int = 5
    scale_resolution_g: float = 0.1
    scale_sigma_g: float = 0.12
    scale_rel_sigma: float = 0.002
    mocap_sigma_mm: float = 0.02
    pinch_cutoff_hz: float = 6.0
    tilt_rate_deg_s: tuple[float, float] = (7.0, 9.0)
    friction_trial_sigma: float = 0.04
    angle_reading_sigma_deg: float = 0.3
    calib_loads_n: tuple[float, ...] = (
        0.3,
        0.6,
        1.0,
        2.0,
        4.0,
        6.0,
        9.0,
        12.0,
        16.0,
        20.0,
        25.0,
        30.0,
    )
    calib_repeats: int = 3
    indenter_radius_m: float = 0.006
    indenter_depth_m: float = 3e-4

    def __post_init__(self):
        if self.n_trials < 2:
            raise ValueError(
                f"MeasurementConfig: n_trials={self.n_trials} must be >= 2 (sample std)"
            )
        if not 0 < self.pinch_cutoff_hz < world.FPS / 2:
            raise ValueError(
                f"MeasurementConfig: pinch_cutoff_hz={self.pinch_cutoff_hz} not in "
                f"(0, {world.FPS / 2})"
            )
        lo, hi = self.tilt_rate_deg_s
        if not 0 < lo <= hi:
            raise ValueError(
                f"MeasurementConfig: tilt_rate_deg_s={self.tilt_rate_deg_s} must be 0 < lo <= hi"
            )
        if len(self.calib_loads_n) < 3 or min(self.calib_loads_n) <= 0:
            raise ValueError(
                f"MeasurementConfig: calib_loads_n={self.calib_loads_n} needs >= 3 positive loads"
            )
        for name in (
            "scale_sigma_g",
            "scale_rel_sigma",
            "mocap_sigma_mm",
            "friction_trial_sigma",
            "angle_reading_sigma_deg",
        ):
            if getattr(self, name) < 0:
                raise ValueError(f"MeasurementConfig: {name}={getattr(self, name)} must be >= 0")


def scale_readings(rng: np.random.Generator, mass_kg: float, cfg: MeasurementConfig) -> np.ndarray:
    """`(n_trials,)` scale readings in grams, rounded to the scale's resolution."""
    grams = 1000.0 * mass_kg
    sigma = np.hypot(cfg.scale_sigma_g, cfg.scale_rel_sigma * grams)
    raw = grams + sigma * rng.standard_normal(cfg.n_trials)
    return np.round(raw / cfg.scale_resolution_g) * cfg.scale_resolution_g


def calibrate_pads(
    rng: np.random.Generator, tactile_cfg: tactile_lib.TactileConfig, cfg: MeasurementConfig
) -> tuple[np.ndarray, np.ndarray]:
    """Fit F = a S + b per pad from simulated known-load presses; returns (a `(3,)`, b `(3,)`)."""
    loads = np.repeat(np.asarray(cfg.calib_loads_n, np.float32), cfg.calib_repeats)
    sdf = jnp.asarray(tactile_lib.indenter_sdf(cfg.indenter_radius_m, cfg.indenter_depth_m))
    keys = jax.random.split(jax.random.key(int(rng.integers(2**31))), len(loads))
    maps = jax.vmap(lambda k, f: tactile_lib.pressure_maps(k, jnp.full((3,), f), sdf, tactile_cfg))(
        keys, jnp.asarray(loads)
    )
    s_N3 = annotation.mean_active_reading(np.asarray(maps))  # (N, 3)
    a, b = [], []
    for pad in range(3):
        live = s_N3[:, pad] > 0  # below the dead band a load reads nothing and cannot be fitted
        ap, bp = annotation.fit_tactile_calibration(s_N3[live, pad], loads[live])
        a.append(ap)
        b.append(bp)
    return np.array(a), np.array(b)


def calibrated_force(tactile_T180x40: np.ndarray, a_3: np.ndarray, b_3: np.ndarray) -> np.ndarray:
    """Per-pad normal force from maps, `(T, 3)` N: F = a S + b where a pad reads, else 0."""
    t = np.asarray(tactile_T180x40)
    maps_T3RC = t.reshape(t.shape[0], 3, hand_lib.PAD_ROWS, hand_lib.PAD_COLS)
    s_T3 = annotation.mean_active_reading(maps_T3RC)
    return np.where(s_T3 > 0, a_3[None] * s_T3 + b_3[None], 0.0)


def stiffness_from_pinch(
    rng: np.random.Generator,
    tactile_T180x40: np.ndarray,
    separation_m_T: np.ndarray,
    a_3: np.ndarray,
    b_3: np.ndarray,
    cfg: MeasurementConfig,
) -> float:
    """Operational stiffness (N/mm) of one recorded pinch trial."""
    force_T3 = calibrated_force(tactile_T180x40, a_3, b_3)
    force_T = force_T3[:, 0] + force_T3[:, 1]
    markers_mm = 1000.0 * np.asarray(separation_m_T, np.float64)
    markers_mm = markers_mm + cfg.mocap_sigma_mm * rng.standard_normal(markers_mm.shape)
    compression_mm = markers_mm[0] - markers_mm
    return annotation.measure_stiffness(
        force_T, compression_mm, world.FPS, cutoff_hz=cfg.pinch_cutoff_hz
    )


def friction_trials(
    rng: np.random.Generator, friction: np.ndarray, cfg: MeasurementConfig, tilt_cfg=None
) -> np.ndarray:
    """`(N, n_trials)` measured friction coefficients of N objects (NaN where nothing slid)."""
    tilt_cfg = tilt_cfg or tilt_rig.TiltConfig()
    mu_N = np.asarray(friction, np.float64)
    n, k = mu_N.shape[0], cfg.n_trials
    contact_NK = mu_N[:, None] * np.exp(cfg.friction_trial_sigma * rng.standard_normal((n, k)))
    rate_NK = np.deg2rad(rng.uniform(*cfg.tilt_rate_deg_s, size=(n, k)))
    theta = tilt_rig.critical_angles(contact_NK.ravel(), rate_NK.ravel(), tilt_cfg).reshape(n, k)
    theta = theta + np.deg2rad(cfg.angle_reading_sigma_deg) * rng.standard_normal((n, k))
    out = np.full((n, k), np.nan)
    ok = np.isfinite(theta)
    out[ok] = annotation.friction_from_angle(np.clip(theta[ok], 0.0, np.deg2rad(89.0)))
    return out


def object_row(spec, mass_g: np.ndarray, stiffness: np.ndarray, friction: np.ndarray) -> dict:
    """One objects.csv row: measured means, sample stds and raw trials, true values, appearance."""
    row = {"object_id": spec.object_id, "name": spec.name, "category": spec.category}
    for key, values in (
        ("mass_g", mass_g),
        ("stiffness_n_per_mm", stiffness),
        ("friction", friction),
    ):
        mean, std = annotation.trial_stats(values)
        row[f"{key}_mean"], row[f"{key}_std"] = mean, std
        for i, v in enumerate(values, start=1):
            row[f"{key}_{i}"] = float(v)
    row["ood_pair"] = spec.ood_pair
    row["sim_mass_g"] = 1000.0 * spec.mass_kg
    row["sim_stiffness_n_per_mm"] = spec.stiffness_n_per_mm
    row["sim_friction"] = spec.friction
    row["sim_crush_mm"] = spec.crush_mm if spec.deformable else None
    row["sim_shape"] = spec.shape
    row.update(spec.appearance)
    return row
