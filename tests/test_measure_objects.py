"""The generator's label measurement refuses what the validator refuses: a pinch whose slope is not
positive is repeated with a new draw, and a table with invalid labels stops the generator before
its episodes. The pinch physics is stubbed (as in tests/test_robot_data.py)."""

import shutil

import jax
import numpy as np
import pytest

from data_pipeline import generate
from data_pipeline.dataset_format import OBJECTS_FILE, DatasetError, read_objects_table
from data_pipeline.validate import check_objects
from vitacphys_jax import annotation
from vitacphys_jax.sim import catalogue, measurement, presets


def test_measure_stiffness_refuses_a_slope_that_is_not_positive():
    fs = 30.0
    t = np.arange(0, 2.0, 1 / fs)
    force = 2.0 * t  # N
    # Hand-worked: x = 0.05 t gives k = 2 / 0.05 = 40 N/mm; a compression that shrinks while the
    # force rises (x = 0.1 - 0.05 t, marker noise swamping a stiff object's pinch) gives -40.
    assert annotation.measure_stiffness(force, 0.05 * t, fs, 6.0) == pytest.approx(40.0, rel=1e-6)
    with pytest.raises(ValueError, match=r"-40 N/mm is not positive.*repeat the trial"):
        annotation.measure_stiffness(force, 0.1 - 0.05 * t, fs, cutoff_hz=6.0)


def _stubs(monkeypatch, negative_first: set):
    """Pinch physics stubbed: a trial's "separation" is its key. A pinch listed in
    `negative_first` as (object index, trial) measures a falling force on its first attempt, so
    `annotation.measure_stiffness` refuses it. Returns the list of pinches measured, in order."""
    queue, measured = [], []

    def fake_batch(embodiment, specs, trials, seed, batch, n_frames):
        queue.extend(trials)  # measure_objects measures a batch's trials in order
        sep = np.stack([np.asarray(jax.random.key_data(t.key(seed)), np.float64) for t in trials])
        return {"tactile": np.zeros((len(trials), 1)), "separation_m": sep}, None

    def fake_stiffness(rng, tactile, separation, a, b, cfg):
        t = queue.pop(0)
        measured.append((t.object_index, t.trial, t.attempt))
        if (t.object_index, t.trial) in negative_first and t.attempt == 0:
            return annotation.measure_stiffness(
                np.linspace(0.0, 4.0, 60), np.linspace(0.1, 0.0, 60), 30.0, cutoff_hz=6.0
            )
        return 1.0 + float(separation.sum()) % 50.0 + rng.random()

    def fake_friction(rng, mu, cfg):
        return mu[:, None] * np.exp(0.05 * rng.standard_normal((len(mu), cfg.n_trials)))

    monkeypatch.setattr(generate, "_run_batch", fake_batch)
    monkeypatch.setattr(measurement, "stiffness_from_pinch", fake_stiffness)
    monkeypatch.setattr(measurement, "friction_trials", fake_friction)
    return measured


def _robot_tiny():
    preset = presets.get("robot-tiny")
    population = catalogue.make_catalogue(0)
    return preset, generate.select_objects(preset, 0), population


def test_a_pinch_with_a_negative_slope_is_measured_again(tmp_path, monkeypatch):
    preset, specs, population = _robot_tiny()
    index = [s.object_id for s in population].index(specs[0].object_id)
    measured = _stubs(monkeypatch, {(index, 1)})
    rows, info = generate.measure_objects(
        tmp_path, specs, preset, 0, 4, False, population=population
    )
    assert not info["reused"]
    assert [m for m in measured if m[:2] == (index, 1)] == [(index, 1, 0), (index, 1, 1)]
    assert len(measured) == len(specs) * preset.measurement_trials + 1
    assert check_objects(rows) == []


def test_the_generator_refuses_an_objects_table_the_validator_refuses(tmp_path, monkeypatch):
    preset, specs, population = _robot_tiny()
    _stubs(monkeypatch, set())
    generate.measure_objects(tmp_path, specs, preset, 0, 4, False, population=population)
    # A table from before the fix: one trial negative. Reusing it must fail, naming the cell.
    bad = tmp_path / "bad"
    bad.mkdir()
    shutil.copy(tmp_path / OBJECTS_FILE, bad / OBJECTS_FILE)
    text = (bad / OBJECTS_FILE).read_text().splitlines()
    header = text[0].split(",")
    cells = text[1].split(",")
    column = header.index("stiffness_n_per_mm_2")
    cells[column] = "-7.1"
    text[1] = ",".join(cells)
    (bad / OBJECTS_FILE).write_text("\n".join(text) + "\n")
    assert read_objects_table(bad)[0]["stiffness_n_per_mm_2"] == -7.1
    with pytest.raises(DatasetError, match=r"row 1\.stiffness_n_per_mm_2.*expected > 0") as error:
        generate.measure_objects(bad, specs, preset, 0, 4, False, population=population)
    assert "measure again" in str(error.value)
