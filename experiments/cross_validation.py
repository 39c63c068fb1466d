"""Rows under our object-level cross-validation (`--cv-folds K`), beside the paper's protocols.

The held-out-object protocol tests a handful of objects per seed (one or two per category), too
few to tell two rows apart. Under `--cv-folds K` each row of heldout.py, ablation_modalities.py
and ablation_losses.py runs the `object_cv` protocol of `data_pipeline.splits` instead: every
non-OOD object is tested once per seed, by a model that never saw it.

Models on the seed axis: a row with S seeds (`--seeds S --first-seed F`) and K folds trains S*K
models together, as the training loop trains seeds (nothing there knows about folds). Model index
i = s*K + f, for split seed s in F..F+S-1 and fold f in 0..K-1, has the split of seed s, fold f
(`i // K`, `i % K`), and its own initialisation and data order: it is the training loop's seed i.
Its test metrics, split and per-object scores are in `metrics_seed<i>.json`, its windows in
`predictions_seed<i>.npz`. The row's metrics of seed s (row_result.json "per_seed") are those of
the pooled test windows of its K folds, every object once, with the same metric function
(`vitacphys_jax.metrics.table_row`); mean and std over the S seeds as for the other protocols.
The row result's "cv" entry keeps the fold count, the model indices and each model's own metrics.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import numpy as np

from data_pipeline.splits import OBJECT_CV, Split, make_split
from vitacphys_jax.metrics import aggregate_seeds, table_row

HELD_OUT_LABEL = "Held-out-object"


def model_seeds(seeds: Sequence[int], folds: int | None) -> list[int]:
    """The training loop's seeds of a row: `seeds` themselves, or with folds, s*K + f per split
    seed s and fold f (seed-major)."""
    if folds is None:
        return list(seeds)
    return [int(s) * folds + f for s in seeds for f in range(folds)]


def seed_and_fold(model: int, folds: int) -> tuple[int, int]:
    """(split seed, fold) of model index `model`."""
    return model // folds, model % folds


def row_splits(loaded, protocol: str, models: Sequence[int], ood: str, folds: int | None):
    """Each model's split: `loaded.split` per seed, or the fold of its split seed under CV."""
    if folds is None:
        return [loaded.split(protocol, m, ood) for m in models]
    if protocol != OBJECT_CV:
        raise ValueError(f"folds={folds} given for a row of protocol {protocol!r}")
    out = []
    for m in models:
        seed, fold = seed_and_fold(m, folds)
        out.append(
            make_split(
                protocol,
                loaded.objects,
                loaded.episodes.object_id,
                seed,
                ood,
                fold=fold,
                folds=folds,
            )
        )
    return out


def _cv_label(label: str) -> str:
    if label.startswith(HELD_OUT_LABEL):  # heldout.py's row, named by its protocol
        return "Object-level CV" + label[len(HELD_OUT_LABEL) :]
    return f"{label} (object-level CV)"


def cv_rows(rows: tuple, folds: int | None) -> tuple:
    """The rows (experiments.variants.Variant) moved to the object_cv protocol when `folds` is
    given, else as they are. Their paper rows stay, labelled as for the paper's held-out-object
    protocol (the paper has no cross-validation)."""
    if folds is None:
        return rows
    out = []
    for v in rows:
        if v.protocol != "held_out_object":
            raise ValueError(
                f"row {v.key!r} has protocol {v.protocol!r}; only held-out-object rows run under "
                "the object-level cross-validation"
            )
        paper = v.paper
        if paper is not None:
            paper = paper._replace(table=f"{paper.table}, for its held-out-object protocol")
        out.append(
            dataclasses.replace(v, protocol=OBJECT_CV, label=_cv_label(v.label), paper=paper)
        )
    return tuple(out)


def payload_entry(protocol: str, folds: int | None) -> dict:
    """What a row's payload gains under CV (nothing otherwise, so other rows keep their
    fingerprints)."""
    if protocol != OBJECT_CV:
        return {}
    if folds is None:
        raise ValueError(f"a row of protocol {OBJECT_CV!r} needs its number of folds")
    return {"cv_folds": folds}


def title(description: str, folds: int | None) -> str:
    """A script's title, saying when its rows ran under the cross-validation."""
    if folds is None:
        return description
    return f"{description}; rows under our object-level {folds}-fold cross-validation instead"


def script_spec(spec, folds: int | None):
    """`spec` (experiments.cli.ScriptSpec) with its title for a CV run."""
    return dataclasses.replace(spec, description=title(spec.description, folds))


def pooled_rows(predictions: dict, stacked: dict, host, num_seeds: int, folds: int) -> list:
    """Per split seed, `table_row` of the pooled test windows of its folds' models.

    predictions / stacked: `experiments.evaluation.evaluate`'s, `(S*K, M, ...)` in model order
    (model_seeds: seed-major); host: HostTables. None for a seed without test windows.
    """
    rows = []
    for j in range(num_seeds):
        parts = {k: [] for k in ("mass_class", "friction_class", "stiffness", "episode")}
        for position in range(j * folds, (j + 1) * folds):
            keep = stacked["weight"][position] > 0
            for k in ("mass_class", "friction_class", "stiffness"):
                parts[k].append(np.asarray(predictions[k][position])[keep])
            parts["episode"].append(stacked["episode"][position][keep])
        episodes = np.concatenate(parts["episode"])
        if episodes.size == 0:
            rows.append(None)
            continue
        preds = {k: np.concatenate(parts[k]) for k in ("mass_class", "friction_class", "stiffness")}
        labels = {
            "mass_class": host.mass_class[episodes],
            "friction_class": host.friction_class[episodes],
            "stiffness": host.stiffness[episodes],
            "episode": episodes,
        }
        rows.append(table_row(preds, labels))
    return rows


def pooled_row(
    row: dict, seeds: Sequence[int], folds: int, predictions: dict, stacked: dict, host
) -> dict:
    """A CV row's result: `row` (outputs.row_result over the models) with per-seed metrics of
    the pooled folds, their mean and std, and "cv" (folds, models, each model's own metrics)."""
    per_seed = pooled_rows(predictions, stacked, host, len(seeds), folds)
    valid = [r for r in per_seed if r is not None]
    agg = aggregate_seeds(valid)
    return {
        **row,
        "n_seeds": len(valid),
        "seeds": list(seeds),
        "per_seed": per_seed,
        "mean": {k: m for k, (m, _) in agg.items()},
        "std": {k: s for k, (_, s) in agg.items()},
        "cv": {"folds": folds, "models": row["seeds"], "per_model": row["per_seed"]},
    }


def describe_split(split: Split) -> dict:
    """What metrics_seed<i>.json records of a model's fold (nothing for the other protocols)."""
    if split.folds is None:
        return {}
    return {"split_seed": split.seed, "fold": split.fold, "folds": split.folds}
