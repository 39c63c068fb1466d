"""Table II: all three protocols (in distribution, held-out-object, one-shot), every column.

    python experiments/table2.py [--rows in_distribution,held_out_object,one_shot]

Each protocol is one row, trained for 3 seeds at once and evaluated on every window of its test
episodes; the table prints our rows (mean +- std) and the paper's, with best and second best
marked. Rows resume independently (`--resume`). Outputs: runs/table2/ (see experiments/runner.py).
"""

from __future__ import annotations

import sys

from experiments.cli import ScriptSpec, parse_options
from experiments.variants import TABLE2_ROWS, select_rows, single_protocol

SPEC = ScriptSpec(
    name="table2",
    description="Table II: physical-property prediction under the three protocols",
    fixed=("protocol",),
    multi_row=True,
)
ROW_KEYS = tuple(r.key for r in TABLE2_ROWS)


def rows(options):
    chosen = select_rows(TABLE2_ROWS, options.rows)
    return tuple(
        single_protocol(
            r.protocol,
            options.ablation or "none",
            options.loss or "ordinal",
            options.weighting or "gradnorm",
        )
        for r in chosen
    )


def main(argv: list[str] | None = None) -> int:
    options = parse_options(argv, SPEC)
    # the training stack (JAX) loads once the options parse: `--help` needs none of it
    from experiments.runner import run_options

    return run_options(SPEC, rows, options)


if __name__ == "__main__":
    sys.exit(main())
