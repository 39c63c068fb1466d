"""The diagnosis ladder on held-out objects: at which input does the network fall below a probe?

    python experiments/ladder.py [--rows tactile_only,ours] [--set train.FIELD=VALUE ...]

Rungs (experiments.variants.LADDER_ROWS), simplest first: tactile content; + tactile flow;
+ text; tactile + visual streams (no text); the full model. Each trains 3 seeds on the
held-out-object splits as heldout.py does (same options, same recipe; `--set` changes every rung
alike; `--cv-folds K` runs every rung and the probes under the object-level cross-validation
instead, every object tested once per seed). Then the linear probes of
`data_pipeline.learnability` are fitted and scored on the same splits (tactile summaries,
appearance columns, majority class), and the table prints every rung beside the tactile probe,
with the first rung that falls below it on each metric. Outputs: runs/ladder/ (results.json gains
"probe").
"""

from __future__ import annotations

import sys

from experiments.cli import ScriptSpec, parse_options
from experiments.cross_validation import cv_rows
from experiments.ladder_table import ladder_markdown
from experiments.variants import LADDER_ROWS, select_rows

SPEC = ScriptSpec(
    name="ladder",
    description="Diagnosis ladder (held-out-object protocol): rungs beside the tactile probe",
    fixed=("protocol", "ablation"),
    multi_row=True,
    cross_validation=True,
)


def rows(options):
    return cv_rows(select_rows(LADDER_ROWS, options.rows), options.cv_folds)


def probe(options, data, seeds) -> dict:
    """The probes of data_pipeline.learnability on the rows' own splits, one row per window."""
    from data_pipeline.learnability import split_probe_rows
    from vitacphys_jax.metrics import aggregate_seeds

    protocol = "object_cv" if options.cv_folds else "held_out_object"
    per_seed = split_probe_rows(
        data.dataset_dir, protocol, tuple(seeds), True, options.ood, options.cv_folds
    )
    out = {}
    for name, seed_rows in per_seed.items():
        agg = aggregate_seeds(seed_rows)
        out[name] = {
            "per_seed": seed_rows,
            "mean": {k: m for k, (m, _) in agg.items()},
            "std": {k: s for k, (_, s) in agg.items()},
        }
    return {"probe": out}


def main(argv: list[str] | None = None) -> int:
    options = parse_options(argv, SPEC)
    # the training stack (JAX) loads once the options parse: `--help` needs none of it
    from experiments.runner import run_options

    return run_options(SPEC, rows, options, extras=probe, report=ladder_markdown)


if __name__ == "__main__":
    sys.exit(main())
