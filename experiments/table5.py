"""Table V: human-to-robot transfer of the predictor (ID and OOD robot episodes).

    python experiments/table5.py --data TRANSFER_DIR --pretrained RUN_DIR [--rows KEY,...]

TRANSFER_DIR holds the robot teleoperation (Tele), matched-action human (H) and robot-style
(Aug) episodes (`python -m data_pipeline.transfer_data`); RUN_DIR is a finished
`experiments/in_distribution.py` run on the human dataset the transfer data takes its labels
from (the paper fine-tunes the in-distribution model pretrained on 80 % of the human episodes).
Six trainings, each tested on the held-back ID teleoperation episodes and on every OOD object's:
from scratch on Tele and on Tele+Aug+H; fine-tuned from the pretrained model on Tele, Tele+H,
Tele+Aug and Tele+Aug+H (the split: `data_pipeline.splits.transfer_split`). Each trains the
seeds at once (seed S fine-tunes the pretrained seed S); rows resume independently. The
fine-tuning recipe is the preset's (same epochs and learning rate as from scratch; the paper
gives none). Outputs: runs/table5/.
"""

from __future__ import annotations

import sys

from experiments.cli import ScriptSpec, parse_options
from experiments.variants import TABLE5_ROWS, select_rows

SPEC = ScriptSpec(
    name="table5",
    description="Table V: human-to-robot transfer (ID and OOD robot teleoperation episodes)",
    fixed=("protocol", "ablation", "loss", "weighting"),
    multi_row=True,
    transfer=True,
)
ROW_KEYS = tuple(r.key for r in TABLE5_ROWS)


def rows(options):
    return select_rows(TABLE5_ROWS, options.rows)


def main(argv: list[str] | None = None) -> int:
    options = parse_options(argv, SPEC)
    # the training stack (JAX) loads once the options parse: `--help` needs none of it
    from experiments.runner import run_options

    return run_options(SPEC, rows, options)


if __name__ == "__main__":
    sys.exit(main())
