"""Turn raw measurement CSVs into the objects table (paper: "Data Annotation").

    python -m data_pipeline.annotate RAW_DIR DATASET_DIR [--trials 5] [--cutoff-hz 10]

RAW_DIR layout (every file UTF-8 CSV with a header; documented in docs/dataset.md):

    objects.csv        object_id, name, category [, ood_pair] [, any other columns, kept]
    mass.csv           object_id, trial, mass_g             (scale readings)
    friction.csv       object_id, trial, angle_deg          (critical sliding angle on silicone)
    calibration.csv    finger, load_n, reading              (known loads; reading = S in [0, 1])
    pinch/<object_id>_<trial>.csv
                       time_s, and either force_n or thumb_reading + index_reading (S per finger),
                       and either displacement_mm (compression) or separation_mm (thumb-index gap)

Per object: mass = mean and sample std of the readings; friction mu = tan(angle), mean and std;
stiffness = `measure_stiffness` of each pinch trial (force = sum of the calibrated thumb and index
forces), mean and std. Writes DATASET_DIR/objects.csv with the raw readings as `_1.._n` columns.
"""

from __future__ import annotations

import argparse
import csv
import math
import sys
from collections import defaultdict
from pathlib import Path

import numpy as np

from data_pipeline.dataset_format import (
    FINGERS,
    MANIFEST_FILE,
    DatasetError,
    Problem,
    write_manifest,
    write_objects_table,
)
from vitacphys_jax.annotation import (
    apply_calibration,
    fit_tactile_calibration,
    friction_from_angle,
    measure_stiffness,
    trial_stats,
)


def _read_csv(
    path: Path, required: tuple[str, ...], problems: list[Problem], name: str
) -> list[dict]:
    if not path.is_file():
        problems.append(Problem(name, "file", "missing"))
        return []
    with open(path, newline="", encoding="utf-8") as f:
        reader = csv.DictReader(f)
        rows = list(reader)
        columns = reader.fieldnames or []
    missing = [c for c in required if c not in columns]
    if missing:
        problems.append(Problem(name, ",".join(missing), "missing column(s)"))
        return []
    return rows


def _float(text, name: str, field: str, problems: list[Problem]) -> float | None:
    try:
        value = float(text)
    except (TypeError, ValueError):
        problems.append(Problem(name, field, f"{text!r} is not a number"))
        return None
    if not math.isfinite(value):
        problems.append(Problem(name, field, f"{text!r} is not finite"))
        return None
    return value


def _per_object_trials(rows, value_column: str, name: str, problems) -> dict[str, dict[int, float]]:
    values: dict[str, dict[int, float]] = defaultdict(dict)
    for i, row in enumerate(rows):
        field = f"row {i + 1}"
        value = _float(row[value_column], name, f"{field}.{value_column}", problems)
        try:
            trial = int(row["trial"])
        except ValueError:
            problems.append(Problem(name, f"{field}.trial", f"{row['trial']!r} is not an integer"))
            continue
        if trial in values[row["object_id"]]:
            problems.append(Problem(name, field, f"duplicate trial {trial} for {row['object_id']}"))
        if value is not None:
            values[row["object_id"]][trial] = value
    return values


def _calibrations(raw_dir: Path, problems) -> dict[str, tuple[float, float]]:
    rows = _read_csv(
        raw_dir / "calibration.csv", ("finger", "load_n", "reading"), problems, "calibration.csv"
    )
    samples = defaultdict(list)
    for i, row in enumerate(rows):
        load = _float(row["load_n"], "calibration.csv", f"row {i + 1}.load_n", problems)
        reading = _float(row["reading"], "calibration.csv", f"row {i + 1}.reading", problems)
        if row["finger"] not in FINGERS:
            problems.append(
                Problem(
                    "calibration.csv",
                    f"row {i + 1}.finger",
                    f"{row['finger']!r}, expected {FINGERS}",
                )
            )
        elif load is not None and reading is not None:
            samples[row["finger"]].append((reading, load))
    fits = {}
    for finger, pairs in samples.items():
        try:
            fits[finger] = fit_tactile_calibration(*zip(*pairs))
        except ValueError as error:
            problems.append(Problem("calibration.csv", f"finger {finger}", str(error)))
    return fits


def _pinch_stiffness(path: Path, name: str, calibration, problems, **fit) -> float | None:
    with open(path, newline="", encoding="utf-8") as f:
        reader = csv.DictReader(f)
        columns = reader.fieldnames or []
        rows = list(reader)
    try:
        table = {c: np.array([float(r[c]) for r in rows]) for c in columns}
    except (TypeError, ValueError) as error:
        problems.append(Problem(name, "values", f"not all numbers ({error})"))
        return None
    if "time_s" not in table:
        problems.append(Problem(name, "time_s", "missing column"))
        return None
    if "force_n" in table:
        force = table["force_n"]
    elif "thumb_reading" in table and "index_reading" in table:
        if not {"thumb", "index"} <= set(calibration):
            problems.append(
                Problem(name, "thumb_reading,index_reading", "no thumb and index calibration")
            )
            return None
        force = sum(
            apply_calibration(table[f"{f}_reading"], *calibration[f]) for f in ("thumb", "index")
        )
    else:
        problems.append(
            Problem(name, "force_n", "missing column (or thumb_reading and index_reading)")
        )
        return None
    if "displacement_mm" in table:
        displacement = table["displacement_mm"]
    elif "separation_mm" in table:
        displacement = table["separation_mm"][0] - table["separation_mm"]
    else:
        problems.append(Problem(name, "displacement_mm", "missing column (or separation_mm)"))
        return None
    dt = np.diff(table["time_s"])
    if dt.size < 1 or not np.all(dt > 0):
        problems.append(Problem(name, "time_s", "must be strictly increasing"))
        return None
    try:
        return measure_stiffness(force, displacement, 1.0 / float(np.median(dt)), **fit)
    except ValueError as error:
        problems.append(Problem(name, "stiffness", str(error)))
        return None


def annotate(
    raw_dir,
    *,
    trials: int = 5,
    cutoff_hz: float = 10.0,
    order: int = 4,
    lo: float = 0.2,
    hi: float = 0.8,
) -> list[dict]:
    """objects.csv rows from the raw measurements in `raw_dir` (layout in the module docstring).

    Raises DatasetError listing every problem (file and field), e.g. a wrong trial count.
    """
    raw_dir = Path(raw_dir)
    problems: list[Problem] = []
    identity = _read_csv(
        raw_dir / "objects.csv", ("object_id", "name", "category"), problems, "objects.csv"
    )
    mass = _per_object_trials(
        _read_csv(raw_dir / "mass.csv", ("object_id", "trial", "mass_g"), problems, "mass.csv"),
        "mass_g",
        "mass.csv",
        problems,
    )
    angles = _per_object_trials(
        _read_csv(
            raw_dir / "friction.csv", ("object_id", "trial", "angle_deg"), problems, "friction.csv"
        ),
        "angle_deg",
        "friction.csv",
        problems,
    )
    calibration = _calibrations(raw_dir, problems) if (raw_dir / "calibration.csv").exists() else {}
    known = {row["object_id"] for row in identity}
    for name, table in (("mass.csv", mass), ("friction.csv", angles)):
        for object_id in sorted(set(table) - known):
            problems.append(Problem(name, f"object {object_id}", "not in objects.csv"))
    rows = []
    for row in identity:
        object_id = row["object_id"]
        out = {k: (v if v != "" else None) for k, v in row.items()}
        measured = {}
        for label, name, table in (
            ("mass_g", "mass.csv", mass),
            ("friction", "friction.csv", angles),
        ):
            values = [table.get(object_id, {})[t] for t in sorted(table.get(object_id, {}))]
            if len(values) != trials:
                problems.append(
                    Problem(
                        name, f"object {object_id}", f"{len(values)} trial(s), expected {trials}"
                    )
                )
                continue
            if label == "friction":
                try:
                    values = list(friction_from_angle(np.deg2rad(values)))
                except ValueError as error:
                    problems.append(Problem(name, f"object {object_id}", str(error)))
                    continue
            measured[label] = values
        pinch_files = sorted((raw_dir / "pinch").glob(f"{object_id}_*.csv"))
        pinch_files = [p for p in pinch_files if p.stem[len(object_id) + 1 :].isdigit()]
        if len(pinch_files) != trials:
            problems.append(
                Problem(
                    "pinch",
                    f"object {object_id}",
                    f"{len(pinch_files)} trial file(s), expected {trials}",
                )
            )
        else:
            k_values = [
                _pinch_stiffness(
                    p,
                    f"pinch/{p.name}",
                    calibration,
                    problems,
                    cutoff_hz=cutoff_hz,
                    order=order,
                    lo=lo,
                    hi=hi,
                )
                for p in pinch_files
            ]
            if all(k is not None for k in k_values):
                measured["stiffness_n_per_mm"] = k_values
        for label, values in measured.items():
            out[f"{label}_mean"], out[f"{label}_std"] = trial_stats(values)
            out.update({f"{label}_{i + 1}": float(v) for i, v in enumerate(values)})
        rows.append(out)
    if problems:
        raise DatasetError(problems)
    return rows


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("raw_dir", type=Path)
    parser.add_argument("dataset_dir", type=Path)
    parser.add_argument("--trials", type=int, default=5, help="trials per object and property")
    parser.add_argument(
        "--cutoff-hz", type=float, default=10.0, help="Butterworth cutoff for the pinch signals"
    )
    parser.add_argument("--order", type=int, default=4)
    parser.add_argument(
        "--update-manifest", action="store_true", help="rewrite manifest.json afterwards"
    )
    args = parser.parse_args(argv)
    try:
        rows = annotate(
            args.raw_dir, trials=args.trials, cutoff_hz=args.cutoff_hz, order=args.order
        )
    except DatasetError as error:
        print(error, file=sys.stderr)
        return 1
    write_objects_table(args.dataset_dir, rows)
    print(f"{'object':<16}{'mass g':>18}{'stiffness N/mm':>20}{'friction':>16}")
    for r in rows:
        print(
            f"{r['object_id']:<16}{r['mass_g_mean']:>11.1f} ±{r['mass_g_std']:<6.2f}"
            f"{r['stiffness_n_per_mm_mean']:>12.3f} ±{r['stiffness_n_per_mm_std']:<7.3f}"
            f"{r['friction_mean']:>9.3f} ±{r['friction_std']:<6.3f}"
        )
    print(f"wrote {args.dataset_dir / 'objects.csv'} ({len(rows)} objects)")
    if args.update_manifest:
        write_manifest(args.dataset_dir)
    elif (args.dataset_dir / MANIFEST_FILE).exists():
        print("manifest.json is now stale: rerun with --update-manifest or call write_manifest")
    return 0


if __name__ == "__main__":
    sys.exit(main())
