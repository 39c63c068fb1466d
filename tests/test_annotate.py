"""The annotation CLI turns raw measurement CSVs with known truth into the right objects table."""

import csv
import math

import numpy as np
import pytest

from data_pipeline import annotate as AN
from data_pipeline.dataset_format import DatasetError, read_objects_table

TRUTH = {  # object_id: (mass g, stiffness N/mm, friction)
    "mug": (310.0, 12.0, 0.55),
    "sponge": (18.0, 0.4, 1.1),
    "ball": (57.0, 2.5, 0.8),
}
CALIBRATION = {"thumb": (10.0, 0.2), "index": (12.0, -0.1), "middle": (11.0, 0.0)}


def _write(path, columns, rows):
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(columns)
        writer.writerows(rows)


@pytest.fixture
def raw(tmp_path):
    rng = np.random.default_rng(0)
    root = tmp_path / "raw"
    _write(
        root / "objects.csv",
        ["object_id", "name", "category", "ood_pair", "colour"],
        [[o, f"a {o}", "kitchen", "", "red"] for o in TRUTH],
    )
    mass_rows, friction_rows = [], []
    for object_id, (mass, k, mu) in TRUTH.items():
        for trial in range(5):
            mass_rows.append([object_id, trial, round(mass + rng.normal(0, 0.2), 1)])
            friction_rows.append(
                [object_id, trial, math.degrees(math.atan(mu)) + rng.normal(0, 0.3)]
            )
            fs = 250.0
            t = np.arange(0, 1.6, 1 / fs)
            x = np.where(t < 1.0, 2.0 * t, 2.0 * (1 - (t - 1.0) / 0.6))
            force = np.where(t < 1.0, k * x, 0.5 * k * x) + rng.normal(0, 0.01 * k, t.size)
            separation = 30.0 - x + rng.normal(0, 0.003, t.size)
            if object_id == "ball":  # a rig that logs the summed force and the finger gap directly
                _write(
                    root / "pinch" / f"{object_id}_{trial}.csv",
                    ["time_s", "force_n", "separation_mm"],
                    zip(t, force, separation),
                )
            else:  # a rig that logs normalised readings per finger
                (a_t, b_t), (a_i, b_i) = CALIBRATION["thumb"], CALIBRATION["index"]
                s_thumb, s_index = (force / 2 - b_t) / a_t, (force / 2 - b_i) / a_i
                _write(
                    root / "pinch" / f"{object_id}_{trial}.csv",
                    ["time_s", "thumb_reading", "index_reading", "displacement_mm"],
                    zip(t, s_thumb, s_index, x),
                )
    _write(root / "mass.csv", ["object_id", "trial", "mass_g"], mass_rows)
    _write(root / "friction.csv", ["object_id", "trial", "angle_deg"], friction_rows)
    loads = np.linspace(0.5, 8.0, 6)
    _write(
        root / "calibration.csv",
        ["finger", "load_n", "reading"],
        [[finger, f, (f - b) / a] for finger, (a, b) in CALIBRATION.items() for f in loads],
    )
    return root


def test_annotate_recovers_known_labels(raw, tmp_path):
    out = tmp_path / "dataset"
    assert AN.main([str(raw), str(out)]) == 0
    rows = {r["object_id"]: r for r in read_objects_table(out)}
    for object_id, (mass, k, mu) in TRUTH.items():
        row = rows[object_id]
        masses = [row[f"mass_g_{i}"] for i in range(1, 6)]
        assert row["mass_g_mean"] == pytest.approx(np.mean(masses)) and row[
            "mass_g_std"
        ] == pytest.approx(np.std(masses, ddof=1))
        assert row["mass_g_mean"] == pytest.approx(mass, abs=0.5)
        assert row["stiffness_n_per_mm_mean"] == pytest.approx(k, rel=0.03)
        assert row["friction_mean"] == pytest.approx(mu, rel=0.03)
        assert row["colour"] == "red" and row["category"] == "kitchen"


def test_annotate_reports_every_problem(raw):
    with open(raw / "mass.csv", "a", newline="") as f:
        csv.writer(f).writerow(["ghost", 0, 1.0])
    (raw / "pinch" / "sponge_4.csv").unlink()
    lines = (raw / "friction.csv").read_text().splitlines()
    (raw / "friction.csv").write_text(
        "\n".join(lines[:-1]) + "\n"
    )  # ball loses its last tilt trial
    with pytest.raises(DatasetError) as info:
        AN.annotate(raw)
    found = {(p.file, p.field) for p in info.value.problems}
    assert ("mass.csv", "object ghost") in found
    assert ("pinch", "object sponge") in found
    assert ("friction.csv", "object ball") in found
    assert AN.main([str(raw), str(raw.parent / "never")]) == 1
