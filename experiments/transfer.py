"""The transfer protocol's wiring (Table V, experiments/table5.py): splits, initialisation, rows.

A Table V training (a `Variant` with `protocol="transfer"`, its `sources` and `init`) trains on
`data_pipeline.splits.transfer_split` of its seed and is tested twice with the same models: on
the held-back in-distribution teleoperation episodes (the row itself) and on every OOD object's
(an additional row, `<key>-ood`). Fine-tuned rows start seed S from seed S of the `--pretrained`
run (`vitacphys_jax.inference.load_predictor`), whose model configuration must be the row's.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from data_pipeline.splits import Split, transfer_ood_test, transfer_split
from experiments.run_record import read_json
from vitacphys_jax.config import EXECUTION_FIELDS, ModelConfig
from vitacphys_jax.inference import load_predictor


def _episode_columns(loaded):
    e = loaded.episodes
    return loaded.objects, e.object_id, e.embodiment, e.clean()


def row_splits(loaded, sources: Sequence[str], seeds: Sequence[int]) -> list[Split]:
    """Each seed's transfer split for a row trained on `sources`."""
    return [transfer_split(*_episode_columns(loaded), seed, tuple(sources)) for seed in seeds]


def ood_split(loaded, split: Split) -> Split:
    """`split` with the OOD episodes as its test set (for evaluation and its per-seed files)."""
    ood = transfer_ood_test(*_episode_columns(loaded))
    objects = tuple(sorted({loaded.episodes.object_id[i] for i in ood}))
    return dataclasses.replace(split, test=ood, test_objects=objects)


PRETRAINED_ROW = "in_distribution"


def _pretrained_config(run: Path | None) -> dict:
    if run is None:
        raise ValueError("fine-tuned rows need --pretrained RUN_DIR")
    config_path = Path(run) / "config.json"
    if not config_path.is_file():
        raise ValueError(f"--pretrained {run}: not a run folder (no config.json)")
    config = read_json(config_path)
    if PRETRAINED_ROW not in config.get("rows", {}):
        raise ValueError(
            f"--pretrained {run}: a run of {config.get('script')}.py without an "
            f"{PRETRAINED_ROW!r} row; the paper fine-tunes the in-distribution model "
            "(experiments/in_distribution.py, or table2.py's in-distribution row)"
        )
    return config


def pretrained_identity(run: Path | None) -> dict:
    """What a fine-tuned row's checkpoints depend on of the pretrained run: its in-distribution
    row's fingerprint."""
    config = _pretrained_config(run)
    return {"row": PRETRAINED_ROW, "fingerprint": config["rows"][PRETRAINED_ROW]["fingerprint"]}


def _comparable(cfg: ModelConfig) -> dict:
    return {k: v for k, v in dataclasses.asdict(cfg).items() if k not in EXECUTION_FIELDS}


def pretrained_variables(run: Path, seeds: Sequence[int], model_cfg: ModelConfig) -> list[dict]:
    """Seed S's variables of the pretrained run, per seed; refuses a run of another model."""
    out = []
    for seed in seeds:
        predictor = load_predictor(run, seed, row=PRETRAINED_ROW)
        theirs, ours = _comparable(predictor.model_cfg), _comparable(model_cfg)
        differ = sorted(k for k in ours if theirs.get(k) != ours[k])
        if differ:
            raise ValueError(
                f"--pretrained {run}: its model differs from this row's in {', '.join(differ)} "
                "(pass the same --preset and --set model.* options)"
            )
        out.append(predictor.variables)
    return out


def _identity(variant) -> dict:
    return {"init": variant.init, "sources": list(variant.sources)}


def id_row(row: dict, variant) -> dict:
    """The ID test row of a Table V training, labelled as the table prints it."""
    return {**row, **_identity(variant), "split": "id", "label": f"ID, {variant.label}"}


def ood_row(row: dict, variant, name: str) -> dict:
    """The OOD test row of a Table V training (same models, the OOD episodes)."""
    paper = variant.paper_ood
    return {
        **row,
        **_identity(variant),
        "key": f"{variant.key}-{name}",
        "trained_as": variant.key,
        "label": f"OOD, {variant.label}",
        "split": name,
        "folder": name,
        "paper": None
        if paper is None
        else {"table": paper.table, "label": paper.label, "mean": paper.mean, "std": paper.std},
    }


def mean_of(rows: list[dict], key: str, column: str) -> float:
    """A Table V row's mean of one column (NaN when the row is missing)."""
    for r in rows:
        if r["key"] == key:
            return float(r["mean"][column])
    return float(np.nan)
