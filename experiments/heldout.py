"""Held-out-object protocol (paper Table II, middle row): the main job.

    python experiments/heldout.py            # default dataset, cpu preset on CPU / paper on GPU

Trains 3 seeds at once (each its own object split, initialisation and data order), evaluates
every window of the held-out test objects, and prints the Table II row (mean +- std) beside the
paper's. `--ablation`, `--loss`, `--weighting` change one thing, as the paper's Tables III and IV
do; `--help` lists every option. Outputs go to runs/heldout/ (see experiments/runner.py).
`--cv-folds K` runs the row under our object-level K-fold cross-validation instead (seeds x K
models, every non-OOD object tested once per seed, experiments/cross_validation.py; outputs:
runs/heldout-cv/).
"""

from __future__ import annotations

import sys

from experiments.cli import ScriptSpec, parse_options
from experiments.cross_validation import cv_rows
from experiments.variants import protocol_rows

SPEC = ScriptSpec(
    name="heldout",
    description="Held-out-object protocol (Table II): unseen objects of seen categories",
    fixed=("protocol",),
    cross_validation=True,
)
_held_out_rows = protocol_rows("held_out_object")


def rows(options):
    return cv_rows(_held_out_rows(options), options.cv_folds)


def main(argv: list[str] | None = None) -> int:
    options = parse_options(argv, SPEC)
    # the training stack (JAX) loads once the options parse: `--help` needs none of it
    from experiments.runner import run_options

    return run_options(SPEC, rows, options)


if __name__ == "__main__":
    sys.exit(main())
