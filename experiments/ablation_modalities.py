"""Table III: the eight input-modality rows on the held-out-object protocol.

    python experiments/ablation_modalities.py [--rows no_text,ours]

Rows (paper order): no_tactile_content, no_visual_content, no_visual_flow, no_tactile_flow,
no_flow, text_only, no_text, ours. A removed stream is not built at all. Each row trains 3 seeds
at once; rows resume independently (`--resume`). Outputs: runs/ablation_modalities/.
`--cv-folds K` runs every row under our object-level K-fold cross-validation instead (seeds x K
models per row, experiments/cross_validation.py; outputs: runs/ablation_modalities-cv/).
"""

from __future__ import annotations

import sys

from experiments.cli import ScriptSpec, parse_options
from experiments.cross_validation import cv_rows
from experiments.variants import TABLE3_ROWS, select_rows

SPEC = ScriptSpec(
    name="ablation_modalities",
    description="Table III: input-modality ablation (held-out-object protocol)",
    fixed=("protocol", "ablation"),
    multi_row=True,
    cross_validation=True,
)
ROW_KEYS = tuple(r.key for r in TABLE3_ROWS)


def rows(options):
    return cv_rows(select_rows(TABLE3_ROWS, options.rows), options.cv_folds)


def main(argv: list[str] | None = None) -> int:
    options = parse_options(argv, SPEC)
    # the training stack (JAX) loads once the options parse: `--help` needs none of it
    from experiments.runner import run_options

    return run_options(SPEC, rows, options)


if __name__ == "__main__":
    sys.exit(main())
