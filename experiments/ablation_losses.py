"""Table IV: loss weighting and loss function on the held-out-object protocol.

    python experiments/ablation_losses.py [--rows manual,dwa,cross_entropy,ours]

Rows (paper order): manual (equal fixed weights), dwa (Dynamic Weight Averaging), cross_entropy
(cross-entropy heads for mass and friction, GradNorm), ours (ordinal heads, GradNorm). Each row
trains 3 seeds at once; rows resume independently (`--resume`). Outputs: runs/ablation_losses/.
"""

from __future__ import annotations

import sys

from experiments.cli import ScriptSpec
from experiments.runner import run_script
from experiments.variants import TABLE4_ROWS, select_rows

SPEC = ScriptSpec(
    name="ablation_losses",
    description="Table IV: multi-task loss weighting and loss functions (held-out-object protocol)",
    fixed=("protocol", "loss", "weighting"),
    multi_row=True,
)
ROW_KEYS = tuple(r.key for r in TABLE4_ROWS)


def rows(options):
    return select_rows(TABLE4_ROWS, options.rows)


def main(argv: list[str] | None = None) -> int:
    return run_script(SPEC, rows, argv)


if __name__ == "__main__":
    sys.exit(main())
