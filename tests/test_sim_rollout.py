"""Checks that the lab behaves like the world (batched MJX rollouts of the simulated person).

23 trials hold controlled series: mass, friction and stiffness varied on one object, a too-weak
grip on a heavy slippery object, and catalogue objects for contact-onset statistics. They run in
physics batches of 2, the batch of the transfer dataset's human trials in tests/test_robot_data.py:
the two files share a worker (tests/conftest.py), so the rollout compiles once for both. (On 2
cores a batch's run time grows with its trials, so 12 batches of 2 run about as long as one of
23, and the compile and trace of a second program, about 20 s, are saved.)
"""

import dataclasses

import jax
import numpy as np
import pytest
from scipy import stats

from vitacphys_jax import annotation, contact
from vitacphys_jax.sim import catalogue, measurement, objects, rollout, tactile

pytestmark = [pytest.mark.mjx, pytest.mark.slow]
N_FRAMES = 54
N_TRIALS = 23
BATCH = 2  # trials per physics batch (the transfer dataset's, see above)


def _box(mass=0.3, friction=0.8, stiffness=40.0, crush=objects.NO_CRUSH):
    base = next(s for s in catalogue.make_catalogue(0) if s.object_id == "tea_box")
    half = (0.032, 0.05, 0.04)
    max_comp = 0.6 if crush == objects.NO_CRUSH else min(1.6 * crush, 0.7 * 2000 * half[0])
    return dataclasses.replace(
        base,
        object_id="probe_box",
        half=half,
        mass_kg=mass,
        inertia=objects.box_inertia(mass, half),
        com=(0.0, 0.0, 0.0),
        friction=friction,
        stiffness_n_per_mm=stiffness,
        crush_mm=crush,
        max_compression_mm=max_comp,
    )


MASSES = (0.05, 0.2, 0.5, 0.9)
FRICTIONS = (0.3, 0.6, 1.2)
STIFFNESSES = (0.2, 1.0, 5.0, 40.0)


@pytest.fixture(scope="module")
def batch():
    specs, protocols, keys, beliefs = [], [], [], []
    series_key = jax.random.key(7)
    for m in MASSES:
        specs.append(_box(mass=m))
        protocols.append("vertical")
        keys.append(series_key)
    for mu in FRICTIONS:
        specs.append(_box(mass=0.3, friction=mu))
        protocols.append("vertical")
        keys.append(series_key)
    for k in STIFFNESSES:
        specs.append(_box(mass=0.1, stiffness=k, crush=20.0))
        protocols.append("pinch")
        keys.append(series_key)
    # A person who takes a heavy, slippery object for a grippy one grips too weakly.
    weak = _box(mass=1.0, friction=0.2)
    specs += [weak, weak]
    protocols += ["vertical", "vertical"]
    keys += [jax.random.key(11), jax.random.key(12)]
    catalogue_specs = [s for s in catalogue.make_catalogue(0) if not s.ood_pair][::5][
        : N_TRIALS - len(specs)
    ]
    for i, s in enumerate(catalogue_specs):
        specs.append(s)
        protocols.append("vertical" if i % 2 else "shaking")
        keys.append(jax.random.key(100 + i))
    assert len(specs) == N_TRIALS
    beliefs = list(specs)
    beliefs[len(MASSES) + len(FRICTIONS) + len(STIFFNESSES)] = _box(mass=1.0, friction=1.5)
    beliefs[len(MASSES) + len(FRICTIONS) + len(STIFFNESSES) + 1] = _box(mass=1.0, friction=1.5)
    key_data = np.stack([np.asarray(jax.random.key_data(k)) for k in keys])
    parts = []
    for i in range(0, N_TRIALS, BATCH):
        # The last batch is padded with its last trial, as the dataset builders pad theirs.
        take = [min(j, N_TRIALS - 1) for j in range(i, i + BATCH)]
        part = rollout.simulate(
            "human",
            [specs[j] for j in take],
            [protocols[j] for j in take],
            jax.random.wrap_key_data(key_data[take]),
            N_FRAMES,
            beliefs=[beliefs[j] for j in take],
        )
        parts.append({k: v[: N_TRIALS - i] for k, v in part.items()})
    rec = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
    return specs, protocols, rec


def _steady_grip(rec, b):
    """Mean thumb force over the last 8 frames (object held up)."""
    return rec["pad_force"][b, -8:, 0].mean()


def test_no_nan_and_shapes(batch):
    _, _, rec = batch
    assert rec["tactile"].shape == (N_TRIALS, N_FRAMES, 180, 40)
    assert rec["tactile"].dtype == np.uint8
    assert rec["qpos"].shape[:2] == (N_TRIALS, N_FRAMES)
    assert np.isfinite(rec["qpos"]).all() and np.isfinite(rec["pad_force"]).all()


def test_heavier_objects_get_a_firmer_grip(batch):
    _, _, rec = batch
    grips = [_steady_grip(rec, b) for b in range(len(MASSES))]
    assert all(np.diff(grips) > 0), grips
    # and each was actually lifted
    for b in range(len(MASSES)):
        assert rec["object_pos"][b, -1, 2] - rec["object_pos"][b, 0, 2] > 0.03


def test_lower_friction_gets_a_firmer_grip(batch):
    _, _, rec = batch
    off = len(MASSES)
    grips = [_steady_grip(rec, off + i) for i in range(len(FRICTIONS))]
    assert all(np.diff(grips) < 0), grips


def test_softer_objects_show_more_finger_displacement_at_the_same_force(batch):
    _, _, rec = batch
    off = len(MASSES) + len(FRICTIONS)
    disp_at_1n = []
    k_measured = []
    cfg = measurement.MeasurementConfig()
    tac = tactile.TactileConfig()
    for i in range(len(STIFFNESSES)):
        b = off + i
        force = rec["pad_force"][b, :, 0] + rec["pad_force"][b, :, 1]
        sep = rec["separation_m"][b]
        touch = int(np.argmax(force > 0.05))
        reach = int(np.argmax(force > 1.0))
        assert force.max() > 1.0
        disp_at_1n.append(1000 * (sep[touch] - sep[reach]))
        k_measured.append(
            measurement.stiffness_from_pinch(
                np.random.default_rng(i),
                rec["tactile"][b],
                sep,
                np.array(tac.calib_a),
                np.array(tac.calib_b),
                cfg,
            )
        )
    assert all(np.diff(disp_at_1n) < 0), disp_at_1n
    # The pinch protocol recovers the ordering of the springs, reading lower than each spring
    # (contact compliance in series).
    assert stats.spearmanr(STIFFNESSES, k_measured).statistic == 1.0
    assert all(km < k for km, k in zip(k_measured, STIFFNESSES))
    assert k_measured[0] > 0.5 * STIFFNESSES[0]


def test_too_weak_a_grip_on_a_heavy_slippery_object_slips(batch):
    _, _, rec = batch
    off = len(MASSES) + len(FRICTIONS) + len(STIFFNESSES)
    for b in (off, off + 1):
        lift_wrist = rec["wrist_pos"][b, -1, 2] - rec["wrist_pos"][b, :, 2].min()
        lift_obj = rec["object_pos"][b, -1, 2] - rec["object_pos"][b, 0, 2]
        assert lift_wrist > 0.02
        assert lift_wrist - lift_obj > 0.01  # dropped, or slid at least 1 cm through the fingers
        # The tactile patch moves (or is lost) while the object slides.
        thumb = rec["tactile"][b, :, :60].astype(float)
        weight = thumb.sum(axis=(1, 2))
        touching = np.flatnonzero(weight > 0)
        assert len(touching) > 3
        rows = (thumb[touching] * np.arange(60)[None, :, None]).sum(axis=(1, 2)) / weight[touching]
        assert np.ptp(rows) > 2.0 or touching[-1] < N_FRAMES - 1


def test_onset_fires_at_first_touch_and_precontact_frames_show_no_contact(batch):
    _, _, rec = batch
    onset = np.asarray(contact.detect_onset(rec["tactile"]))
    force = rec["pad_force"].max(axis=-1)
    for b in range(N_TRIALS):
        first = int(np.argmax(force[b] > 0))
        assert force[b].max() > 0.2
        assert 5 <= onset[b] <= N_FRAMES - 30, (b, onset[b])
        assert 0 <= onset[b] - first <= 2, (b, onset[b], first)
        # Precontact frames: at most a touch below the sensor's dead band, and no reading.
        pre = slice(onset[b] - 5, onset[b])
        assert force[b, pre].max() < 0.1, (b, force[b, pre])
        assert contact.response(rec["tactile"][b, pre]).max() <= contact.ContactConfig().threshold


def test_calibrated_maps_recover_pad_forces_in_rollouts(batch):
    _, _, rec = batch
    tac = tactile.TactileConfig()
    maps = rec["tactile"].reshape(N_TRIALS, N_FRAMES, 3, 60, 40)
    s = annotation.mean_active_reading(maps)
    f_cal = np.array(tac.calib_a) * s + np.array(tac.calib_b) * (s > 0)
    f_true = rec["pad_force"]
    firm = f_true > 1.0
    rel = np.abs(f_cal[firm] - f_true[firm]) / f_true[firm]
    assert np.median(rel) < 0.05 and np.percentile(rel, 95) < 0.2
