"""Fit, store and read a dataset's label ontology (`DIR/ontology.json`).

The ontology is fitted once on every object's measured means in objects.csv (mass and friction:
exact 1-D k-means with three clusters, boundaries at the centroid midpoints; stiffness: ten
quantile bins) and then only read: splits, seeds and experiments never refit it. ontology.json
records the sha256 of the objects.csv it was fitted on, so a changed objects table is detected.

    python -m data_pipeline.ontology DIR            # fit if absent; check if present
    python -m data_pipeline.ontology DIR --refit    # objects.csv changed on purpose: fit again
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

import numpy as np

from data_pipeline.dataset_format import (
    OBJECTS_FILE,
    ONTOLOGY_FILE,
    DatasetError,
    Problem,
    atomic_write_bytes,
    read_objects_table,
    sha256_file,
)
from vitacphys_jax.ontology import CLASS_NAMES, Ontology, fit_ontology

ONTOLOGY_FORMAT = "vitacphys-ontology"
ONTOLOGY_VERSION = 1


def fit_dataset_ontology(dataset_dir: str | os.PathLike) -> Ontology:
    """Fit the ontology on all objects of `dataset_dir/objects.csv` (OOD-tagged ones included)."""
    rows = read_objects_table(dataset_dir)
    return fit_ontology(
        np.array([r["mass_g_mean"] for r in rows]),
        np.array([r["friction_mean"] for r in rows]),
        np.array([r["stiffness_n_per_mm_mean"] for r in rows]),
    )


def write_ontology(dataset_dir: str | os.PathLike, *, refit: bool = False) -> Ontology:
    """Fit and atomically write ontology.json, unless a current one exists (then it is returned).

    Raises DatasetError when ontology.json was fitted on a different objects.csv and refit is False.
    """
    dataset_dir = Path(dataset_dir)
    path = dataset_dir / ONTOLOGY_FILE
    if path.exists() and not refit:
        return read_ontology(dataset_dir)
    ontology = fit_dataset_ontology(dataset_dir)
    record = {
        "format": ONTOLOGY_FORMAT,
        "format_version": ONTOLOGY_VERSION,
        "objects_sha256": sha256_file(dataset_dir / OBJECTS_FILE),
        "classes": list(CLASS_NAMES),
        "method": "mass, friction: exact 1-D k-means (k=3) on all objects' means, "
        "boundaries at centroid "
        "midpoints; stiffness: edges at the 10%..90% quantiles of all objects' mean stiffness",
        **ontology.to_dict(),
    }
    atomic_write_bytes(path, (json.dumps(record, indent=1) + "\n").encode())
    return ontology


def read_ontology(dataset_dir: str | os.PathLike, *, check_objects: bool = True) -> Ontology:
    """Read ontology.json; DatasetError if missing, malformed or (check_objects) stale."""
    dataset_dir = Path(dataset_dir)
    path = dataset_dir / ONTOLOGY_FILE
    if not path.is_file():
        raise DatasetError(
            [Problem(ONTOLOGY_FILE, "file", "missing (run `python -m data_pipeline.ontology DIR`)")]
        )
    try:
        record = json.loads(path.read_text(encoding="utf-8"))
        ontology = Ontology.from_dict(record)
    except (json.JSONDecodeError, UnicodeDecodeError, ValueError, TypeError) as error:
        raise DatasetError([Problem(ONTOLOGY_FILE, "file", f"malformed ({error})")]) from error
    if record.get("format") != ONTOLOGY_FORMAT or record.get("format_version") != ONTOLOGY_VERSION:
        raise DatasetError(
            [
                Problem(
                    ONTOLOGY_FILE,
                    "format_version",
                    f"expected {ONTOLOGY_FORMAT} v{ONTOLOGY_VERSION}",
                )
            ]
        )
    if (
        check_objects
        and (dataset_dir / OBJECTS_FILE).is_file()
        and record.get("objects_sha256") != sha256_file(dataset_dir / OBJECTS_FILE)
    ):
        raise DatasetError(
            [
                Problem(
                    ONTOLOGY_FILE,
                    "objects_sha256",
                    "fitted on a different objects.csv (refit deliberately with --refit)",
                )
            ]
        )
    return ontology


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("dataset_dir", type=Path)
    parser.add_argument(
        "--refit", action="store_true", help="fit again although ontology.json exists"
    )
    args = parser.parse_args(argv)
    existed = (args.dataset_dir / ONTOLOGY_FILE).exists()
    try:
        ontology = write_ontology(args.dataset_dir, refit=args.refit)
        rows = read_objects_table(args.dataset_dir)
    except DatasetError as error:
        print(error, file=sys.stderr)
        return 1
    print(f"{'kept' if existed and not args.refit else 'wrote'} {args.dataset_dir / ONTOLOGY_FILE}")
    for name, key, unit in (("mass", "mass_g_mean", "g"), ("friction", "friction_mean", "")):
        values = np.array([r[key] for r in rows])
        counts = np.bincount(getattr(ontology, f"{name}_class")(values), minlength=3)
        centroids = ", ".join(f"{c:.4g}" for c in getattr(ontology, f"{name}_centroids"))
        bounds = ", ".join(f"{b:.4g}" for b in getattr(ontology, f"{name}_boundaries"))
        print(
            f"{name:9s} centroids [{centroids}] {unit}  boundaries [{bounds}]  "
            f"objects per class {counts.tolist()}"
        )
    edges = ", ".join(f"{e:.3g}" for e in ontology.stiffness_edges)
    print(f"stiffness bin edges (N/mm): [{edges}]")
    return 0


if __name__ == "__main__":
    sys.exit(main())
