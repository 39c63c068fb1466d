"""In-distribution protocol: new episodes of seen objects (paper Table II, top row).

    python experiments/in_distribution.py

Trains 3 seeds at once (each its own split, initialisation and data order), evaluates
every window of the test episodes, and prints the Table II row (mean +- std) beside the
paper's. `--ablation`, `--loss`, `--weighting` change one thing, as the paper's Tables III and IV
do; `--help` lists every option. Outputs go to runs/in_distribution/ (see experiments/runner.py).
"""

from __future__ import annotations

import sys

from experiments.cli import ScriptSpec, parse_options
from experiments.variants import protocol_rows

SPEC = ScriptSpec(
    name="in_distribution",
    description="In-distribution protocol (Table II): new episodes of seen objects",
    fixed=("protocol",),
)


rows = protocol_rows("in_distribution")


def main(argv: list[str] | None = None) -> int:
    options = parse_options(argv, SPEC)
    # the training stack (JAX) loads once the options parse: `--help` needs none of it
    from experiments.runner import run_options

    return run_options(SPEC, rows, options)


if __name__ == "__main__":
    sys.exit(main())
