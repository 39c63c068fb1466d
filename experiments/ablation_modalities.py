"""Table III: the eight input-modality rows on the held-out-object protocol.

    python experiments/ablation_modalities.py [--rows no_text,ours]

Rows (paper order): no_tactile_content, no_visual_content, no_visual_flow, no_tactile_flow,
no_flow, text_only, no_text, ours. A removed stream is not built at all. Each row trains 3 seeds
at once; rows resume independently (`--resume`). Outputs: runs/ablation_modalities/.
"""

from __future__ import annotations

import sys

from experiments.cli import ScriptSpec
from experiments.runner import run_script
from experiments.variants import TABLE3_ROWS, select_rows

SPEC = ScriptSpec(
    name="ablation_modalities",
    description="Table III: input-modality ablation (held-out-object protocol)",
    fixed=("protocol", "ablation"),
    multi_row=True,
)
ROW_KEYS = tuple(r.key for r in TABLE3_ROWS)


def rows(options):
    return select_rows(TABLE3_ROWS, options.rows)


def main(argv: list[str] | None = None) -> int:
    return run_script(SPEC, rows, argv)


if __name__ == "__main__":
    sys.exit(main())
