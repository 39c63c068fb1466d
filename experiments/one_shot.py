"""One-shot protocol: one training object per category (paper Table II, bottom row).

    python experiments/one_shot.py

Trains 3 seeds at once (each its own split, initialisation and data order), evaluates
every window of the test episodes, and prints the Table II row (mean +- std) beside the
paper's. `--ablation`, `--loss`, `--weighting` change one thing, as the paper's Tables III and IV
do; `--help` lists every option. Outputs go to runs/one_shot/ (see experiments/runner.py).
"""

from __future__ import annotations

import sys

from experiments.cli import ScriptSpec
from experiments.runner import run_script
from experiments.variants import protocol_rows

SPEC = ScriptSpec(
    name="one_shot",
    description="One-shot protocol (Table II): one training object per category",
    fixed=("protocol",),
)


rows = protocol_rows("one_shot")


def main(argv: list[str] | None = None) -> int:
    return run_script(SPEC, rows, argv)


if __name__ == "__main__":
    sys.exit(main())
