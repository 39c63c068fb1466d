"""Table IV: loss weighting and loss function on the held-out-object protocol.

    python experiments/ablation_losses.py [--rows manual,dwa,cross_entropy,ours]

Rows (paper order): manual (equal fixed weights), dwa (Dynamic Weight Averaging), cross_entropy
(cross-entropy heads for mass and friction, GradNorm), ours (ordinal heads, GradNorm). Each row
trains 3 seeds at once; rows resume independently (`--resume`). Outputs: runs/ablation_losses/.
`--cv-folds K` runs every row under our object-level K-fold cross-validation instead (seeds x K
models per row, experiments/cross_validation.py; outputs: runs/ablation_losses-cv/).
"""

from __future__ import annotations

import sys

from experiments.cli import ScriptSpec, parse_options
from experiments.cross_validation import cv_rows
from experiments.variants import TABLE4_ROWS, select_rows

SPEC = ScriptSpec(
    name="ablation_losses",
    description="Table IV: multi-task loss weighting and loss functions (held-out-object protocol)",
    fixed=("protocol", "loss", "weighting"),
    multi_row=True,
    cross_validation=True,
)
ROW_KEYS = tuple(r.key for r in TABLE4_ROWS)


def rows(options):
    return cv_rows(select_rows(TABLE4_ROWS, options.rows), options.cv_folds)


def main(argv: list[str] | None = None) -> int:
    options = parse_options(argv, SPEC)
    # the training stack (JAX) loads once the options parse: `--help` needs none of it
    from experiments.runner import run_options

    return run_options(SPEC, rows, options)


if __name__ == "__main__":
    sys.exit(main())
