"""Per-object scores of a row, and paired per-object differences between two rows.

    python -m experiments.paired ROW_A ROW_B    # row folders (the run folder of a one-row script)

Per object, from its test windows: mass and friction accuracy, the fraction of its windows
predicted right, each of its episodes weighing equally as in the table's episode-balanced
accuracy (`metrics.episode_weights` within the object); stiffness MAPE, the mean absolute
percentage error of its windows. The runner writes them per model into metrics_seed<i>.json
("per_object"), so that archived records (results/, which keep no predictions) keep them too.

A row's score of an object is its mean over the seeds that tested it: under the object-level
cross-validation (experiments.cross_validation) every seed tests every non-OOD object once. For
two rows trained on the same dataset, seeds and folds, the paired difference of an object is the
first row's score minus the second's; reported are its mean over objects, a 95% Student t
interval of that mean (n - 1 degrees of freedom, the objects taken as independent units: the
interval covers the spread between objects, and training noise only as far as the seed mean
leaves it), "resolved" when the interval excludes 0, and how many objects favour each row (by
the metric's direction; equal scores are ties).
"""

from __future__ import annotations

import argparse
import math
import sys
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
from scipy import stats

from experiments.run_record import flatten, read_json
from experiments.tables import COLUMNS, HIGHER_IS_BETTER
from vitacphys_jax.metrics import accuracy, episode_weights, mape

METRICS = ("mass_acc", "stiffness_mape", "friction_acc")
CONFIDENCE = 0.95
METHOD = "Student t interval over objects"


def object_scores(
    predictions: Mapping[str, np.ndarray],
    labels: Mapping[str, np.ndarray],
    object_ids: Sequence[str],
) -> dict[str, dict]:
    """Per object id (sorted): windows, episodes and METRICS from its windows.

    predictions: "mass_class", "friction_class", "stiffness" (N,); labels: the same three and
    "episode" (N,); object_ids: (N,) the object of each window.
    """
    obj = np.asarray(object_ids, dtype=object).reshape(-1)
    episode = np.asarray(labels["episode"]).reshape(-1)
    columns = {
        f"{side}_{k}": np.asarray(source[k]).reshape(-1)
        for side, source in (("pred", predictions), ("true", labels))
        for k in ("mass_class", "friction_class", "stiffness")
    }
    for name, x in (("episode", episode), *columns.items()):
        if x.shape != obj.shape:
            raise ValueError(
                f"object_scores: {name} has {x.shape[0]} values, object_ids {obj.shape[0]}"
            )
    out = {}
    for o in sorted(set(obj.tolist())):
        m = obj == o
        w = episode_weights(episode[m])
        out[str(o)] = {
            "windows": int(m.sum()),
            "episodes": int(np.unique(episode[m]).size),
            "mass_acc": accuracy(columns["true_mass_class"][m], columns["pred_mass_class"][m], w),
            "friction_acc": accuracy(
                columns["true_friction_class"][m], columns["pred_friction_class"][m], w
            ),
            "stiffness_mape": mape(columns["true_stiffness"][m], columns["pred_stiffness"][m]),
        }
    return out


def row_folder(run_dir: Path, key: str) -> Path:
    """A row's folder in a run folder (the run folder itself for one-row scripts)."""
    return run_dir / key if (run_dir / key).is_dir() else run_dir


def _models_by_seed(row: Mapping) -> list[tuple[int, int]]:
    """(model index, split seed) of a row's models: under CV from its "cv" entry, else one model
    per seed."""
    cv = row.get("cv")
    if cv:
        return [(int(m), int(m) // int(cv["folds"])) for m in cv["models"]]
    return [(int(s), int(s)) for s in row["seeds"]]


def load_per_object(folder: Path, row: Mapping) -> dict[str, dict[int, dict]] | None:
    """Per object, per split seed, its scores (object_scores) from the row's metrics_seed<i>.json
    files; None when a model's file has no per-object scores (a run from before they existed).

    Raises ValueError when a seed tested an object twice (a record that is not a CV row's).
    """
    out: dict[str, dict[int, dict]] = {}
    for model, seed in _models_by_seed(row):
        record = read_json(folder / f"metrics_seed{model}.json")
        if record.get("per_object") is None:
            return None
        for obj, scores in record["per_object"].items():
            if seed in out.setdefault(obj, {}):
                raise ValueError(
                    f"{folder}: object {obj!r} is tested twice in split seed {seed} "
                    f"(again by model {model})"
                )
            out[obj][seed] = scores
    return out


def mean_over_seeds(per_object: Mapping[str, Mapping[int, Mapping]], metric: str) -> dict:
    """Per object: the mean of `metric` over the seeds that tested it."""
    return {
        obj: float(np.mean([s[metric] for s in seeds.values()]))
        for obj, seeds in per_object.items()
    }


def paired_difference(
    first: Mapping[str, float],
    second: Mapping[str, float],
    metric: str,
    higher_is_better: bool | None = None,
):
    """The per-object differences first - second of one metric: mean, 95% t interval, counts.

    Both rows must score the same objects. The interval is NaN with fewer than two objects.
    higher_is_better: the metric's direction, for a metric outside the predictor's tables (a
    grasp success rate); None reads it from HIGHER_IS_BETTER.
    """
    if higher_is_better is None:
        if metric not in HIGHER_IS_BETTER:
            raise ValueError(f"metric={metric!r}, expected one of {sorted(HIGHER_IS_BETTER)}")
        higher_is_better = HIGHER_IS_BETTER[metric]
    if set(first) != set(second):
        only_a, only_b = sorted(set(first) - set(second)), sorted(set(second) - set(first))
        raise ValueError(
            f"paired_difference({metric}): the rows scored other objects (only the first: "
            f"{only_a[:5]}, only the second: {only_b[:5]}); pair rows of the same dataset, "
            "seeds and folds"
        )
    ids = sorted(first)
    d = np.asarray([first[o] - second[o] for o in ids], np.float64)
    n = d.size
    mean = float(d.mean()) if n else float("nan")
    low = high = float("nan")
    if n >= 2:
        half = stats.t.ppf(0.5 + CONFIDENCE / 2, n - 1) * d.std(ddof=1) / math.sqrt(n)
        low, high = mean - float(half), mean + float(half)
    wins = d > 0 if higher_is_better else d < 0
    losses = d < 0 if higher_is_better else d > 0
    return {
        "metric": metric,
        "objects": n,
        "mean": mean,
        "low": low,
        "high": high,
        "confidence": CONFIDENCE,
        "method": METHOD,
        "favours_first": int(wins.sum()),
        "favours_second": int(losses.sum()),
        "ties": int(n - wins.sum() - losses.sum()),
        "resolved": bool(math.isfinite(low) and (low > 0 or high < 0)),
    }


def paired_comparison(per_object_a, per_object_b, metrics: Sequence[str] = METRICS) -> dict:
    """Per metric, paired_difference of the two rows' seed-mean per-object scores."""
    return {
        m: paired_difference(mean_over_seeds(per_object_a, m), mean_over_seeds(per_object_b, m), m)
        for m in metrics
    }


def _decimals(metric: str) -> int:
    return {c[0]: c[3] for c in COLUMNS}[metric]


def describe(p: dict, first: str = "the first", second: str = "the second") -> str:
    """One paired difference in words, for RESULTS.md and the command line."""
    dec = _decimals(p["metric"])
    ci = (
        f"{round(p['confidence'] * 100)}% CI [{p['low']:+.{dec}f}, {p['high']:+.{dec}f}]"
        if math.isfinite(p["low"])
        else "no interval (fewer than 2 objects)"
    )
    state = "resolved" if p["resolved"] else "not resolved (the interval includes 0)"
    return (
        f"paired per-object difference {p['mean']:+.{dec}f}, {ci} over {p['objects']} objects; "
        f"{p['favours_first']} favour {first}, {p['favours_second']} {second}, "
        f"{p['ties']} tie: {state}"
    )


def _row_record(folder: Path) -> tuple[dict, dict]:
    """(row_result.json, the row's payload from its run's config.json) of a row folder."""
    if not (folder / "row_result.json").is_file():
        raise ValueError(f"{folder}: no row_result.json (not a finished row folder)")
    row = read_json(folder / "row_result.json")
    for run in (folder, folder.parent):
        if (run / "config.json").is_file():
            rows = read_json(run / "config.json").get("rows", {})
            if row["key"] in rows:
                return row, rows[row["key"]]["payload"]
    raise ValueError(f"{folder}: no config.json naming row {row['key']!r} here or one level up")


def main(argv: list[str] | None = None) -> int:
    from experiments.findings import VARIED_FIELDS  # findings imports this module

    parser = argparse.ArgumentParser(
        prog="python -m experiments.paired", description=__doc__.split("\n")[0]
    )
    parser.add_argument("first", type=Path, help="row folder of the first row")
    parser.add_argument("second", type=Path, help="row folder of the second row")
    args = parser.parse_args(argv)
    try:
        (row_a, payload_a), (row_b, payload_b) = map(_row_record, (args.first, args.second))
        fa, fb = flatten(payload_a), flatten(payload_b)
        differ = sorted(
            k for k in (set(fa) | set(fb)) - set(VARIED_FIELDS) if fa.get(k) != fb.get(k)
        )
        if differ:
            raise ValueError(
                f"the rows were trained with other settings besides what a table varies: {differ}"
            )
        objects = [load_per_object(f, r) for f, r in ((args.first, row_a), (args.second, row_b))]
        if None in objects:
            raise ValueError("a row's records have no per-object scores (a run from before them)")
        result = paired_comparison(*objects)
    except ValueError as error:
        print(f"error: {error}", file=sys.stderr)
        return 2
    print(f"First: {args.first} ({row_a['label']}); second: {args.second} ({row_b['label']})")
    for m, p in result.items():
        print(f"- {m}: {describe(p)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
