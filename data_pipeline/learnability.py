"""Learnability probe of a dataset: can simple classifiers read the labels from touch, from looks?

    python -m data_pipeline.learnability DIR [--folds 5]

Two logistic-regression classifiers (scikit-learn) predict each episode's mass and friction
class (the dataset's fixed ontology) on held-out objects (grouped cross-validation: every
object's episodes are in one fold):

- tactile: summary features of the episode's tactile maps only -- levels and changes of the grip
  signal (sum of the pads' normalised readings S, as in the paper), thumb-versus-fingers force
  swings, patch size and patch motion;
- appearance: only the objects.csv appearance columns (shape, size, colour, material, finish,
  fill), the information a describer of the pre-contact frames has.

For the benchmark to be meaningful, touch must beat looks on mass and friction.

Stiffness gets the same two feature sets in a ridge regression of log stiffness (the scale on
which the model's stiffness head is trained), scored on held-out objects by the Pearson r of the
log values and by MAPE in N/mm, beside the constant prediction (the training folds' mean) that
any regressor must beat.

`--windows` probes what the model is given instead of whole episodes: one row per window (every
window end t of every episode, as the evaluation takes them), its tactile features computed from
the window's 15 sampled maps only (`vitacphys_jax.windows.sampled_frames`: the windows near
contact repeat the contact frame). The scores weigh every window alike, which is episode-balanced
as the paper's are when all episodes have the same length after contact (true of the simulated
lab's datasets). The gap between the two probes is the information a window lacks against its
whole episode.

`--split held_out_object --seeds 0,1,2` scores the probes on the experiments' own splits
instead of the folds (`data_pipeline.splits.make_split`, OOD-pair objects excluded): fitted on
each seed's training objects, scored on its test objects with the model table's metrics
(`vitacphys_jax.metrics`: accuracy, and Pearson r and MAPE of stiffness in N/mm), mean and std
over seeds, so that a probe's row sits beside the model's row of the same protocol. On a simulated
dataset these splits also get a "truth" row: the same classifiers and regression on the
simulator's true mass, stiffness and friction, i.e. how far the measured labels let even a
perfect reader of the physics go (the labels' measurement noise sets that ceiling, not the data).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np

from data_pipeline.dataset_format import (
    episode_path,
    list_episode_ids,
    read_episode,
    read_objects_table,
)
from data_pipeline.ontology import read_ontology
from vitacphys_jax import annotation

APPEARANCE_CATEGORICAL = (
    "appearance_shape",
    "appearance_color",
    "appearance_material",
    "appearance_finish",
    "appearance_fill",
)


def tactile_features(tactile_T180x40: np.ndarray, contact_index: int) -> np.ndarray:
    """Summary features of one episode's maps (after contact), `(F,)` float64."""
    t = np.asarray(tactile_T180x40)[contact_index:]
    pads = t.reshape(t.shape[0], 3, 60, 40)
    s_T3 = annotation.mean_active_reading(pads)  # (T, 3)
    g_T = s_T3.sum(axis=1)
    area_T = (pads > 0).sum(axis=(2, 3)).sum(axis=1)
    T = len(g_T)
    early, late = g_T[2:7].mean(), g_T[T - 10 :].mean()
    swing = np.std(s_T3[:, 0] - s_T3[:, 1] - s_T3[:, 2]) / (g_T.mean() + 1e-6)
    rows = np.arange(60)[None, :, None]
    mass_thumb = pads[:, 0].astype(float)
    centroid = (mass_thumb * rows).sum(axis=(1, 2)) / np.maximum(mass_thumb.sum(axis=(1, 2)), 1e-6)
    touching = mass_thumb.sum(axis=(1, 2)) > 0
    drift = np.ptp(centroid[touching]) if touching.sum() > 1 else 0.0
    profile = np.log1p(100 * g_T[np.linspace(0, T - 1, 8).round().astype(int)])
    return np.concatenate(
        [
            [np.log1p(100 * late), np.log1p(100 * g_T.max()), np.log1p(100 * early)],
            [
                np.log((late + 1e-3) / (early + 1e-3)),
                swing,
                np.log1p(area_T[T - 10 :].mean()),
                drift,
            ],
            [float(np.argmax(g_T)) / T, np.std(np.diff(g_T)) / (g_T.mean() + 1e-6)],
            profile,
        ]
    )


def has_appearance(rows: list[dict]) -> bool:
    """Whether every object has the appearance columns the appearance probe reads (a real rig's
    objects table may have none: docs/dataset.md)."""
    return all(str(r.get("appearance_size_mm", "")).strip() for r in rows)


def appearance_features(rows: list[dict]) -> dict[str, np.ndarray]:
    """object_id -> appearance feature vector (one-hot categories, log sizes and volume)."""
    vocab = {c: sorted({str(r.get(c, "")) for r in rows}) for c in APPEARANCE_CATEGORICAL}
    out = {}
    for r in rows:
        dims = np.array([float(v) for v in str(r["appearance_size_mm"]).split("x")])
        onehot = [
            np.array([str(r.get(c, "")) == v for v in vocab[c]], float)
            for c in APPEARANCE_CATEGORICAL
        ]
        out[r["object_id"]] = np.concatenate([np.log(dims), [np.log(dims).sum()], *onehot])
    return out


TRUTH_COLUMNS = ("sim_mass_g", "sim_stiffness_n_per_mm", "sim_friction")


def truth_features(rows: list[dict]) -> dict[str, np.ndarray] | None:
    """object_id -> the simulator's true parameters (log mass, log stiffness, friction), or None
    when objects.csv lacks them (a real rig's). A probe on these reads what a model that knew the
    physics exactly could score against the measured labels: the labels' own ceiling."""
    if not all(isinstance(r.get(c), float) for r in rows for c in TRUTH_COLUMNS):
        return None
    return {
        r["object_id"]: np.array(
            [np.log(r["sim_mass_g"]), np.log(r["sim_stiffness_n_per_mm"]), r["sim_friction"]]
        )
        for r in rows
    }


def window_frames(length: int, contact: int) -> np.ndarray:
    """`(length - contact, 15)` sampled frame indices of every window of an episode, t = c..T-1."""
    from vitacphys_jax.windows import sampled_frames

    t = np.arange(contact, length, dtype=np.int32)
    return np.asarray(sampled_frames(np.full_like(t, contact), t))


def episode_table(dataset_dir: str | Path, windows: bool = False):
    """Features and labels of every episode (windows=True: of every window of every episode).

    Returns (X_tactile, X_appearance, y_mass, y_friction, groups, stiffness): feature matrices
    `(E, F)`, class labels `(E,)` int, object ids `(E,)` and stiffness labels `(E,)` in N/mm;
    with windows=True, E counts windows and a window's tactile features come from its 15
    sampled maps only.
    """
    dataset_dir = Path(dataset_dir)
    rows = read_objects_table(dataset_dir)
    by_id = {r["object_id"]: r for r in rows}
    ontology = read_ontology(dataset_dir)
    # Without appearance columns the appearance rows are empty (0 features) and not probed.
    looks = appearance_features(rows) if has_appearance(rows) else None
    xt, xa, ym, yf, groups, stiffness = [], [], [], [], [], []
    for eid in list_episode_ids(dataset_dir):
        ep = read_episode(episode_path(dataset_dir, eid), fields=("tactile",))
        attrs = ep["attrs"]
        obj = by_id[attrs["object_id"]]
        protocol = float(attrs["protocol"] == "shaking")
        tactile, contact = ep["tactile"], int(attrs["contact_index"])
        if windows:
            rows_t = [tactile_features(tactile[f], 0) for f in window_frames(len(tactile), contact)]
        else:
            rows_t = [tactile_features(tactile, contact)]
        for features in rows_t:
            xt.append(np.concatenate([features, [protocol]]))
            xa.append(np.concatenate([looks[obj["object_id"]], [protocol]]) if looks else [])
            ym.append(int(ontology.mass_class(obj["mass_g_mean"])))
            yf.append(int(ontology.friction_class(obj["friction_mean"])))
            groups.append(obj["object_id"])
            stiffness.append(float(obj["stiffness_n_per_mm_mean"]))
    return (
        np.array(xt),
        np.array(xa),
        np.array(ym),
        np.array(yf),
        np.array(groups),
        np.array(stiffness),
    )


def object_folds(groups: np.ndarray, folds: int, seed: int) -> np.ndarray:
    """Fold index `(E,)` of each episode: objects shuffled by `seed`, dealt round-robin to folds."""
    objects = np.unique(groups)
    rng = np.random.default_rng(seed)
    fold_of = dict(zip(rng.permutation(objects), np.arange(len(objects)) % folds))
    return np.array([fold_of[g] for g in groups])


def _classifier():
    from sklearn.linear_model import LogisticRegression
    from sklearn.pipeline import make_pipeline
    from sklearn.preprocessing import StandardScaler

    return make_pipeline(StandardScaler(), LogisticRegression(C=0.5, max_iter=2000))


def _boosted_classifier():
    from sklearn.ensemble import HistGradientBoostingClassifier

    # Fixed seed: the same split gives the same probe (boosting subsamples only with early
    # stopping, which the small training sets turn on).
    return HistGradientBoostingClassifier(max_iter=200, learning_rate=0.05, random_state=0)


def _boosted_regressor():
    from sklearn.ensemble import HistGradientBoostingRegressor

    return HistGradientBoostingRegressor(max_iter=200, learning_rate=0.05, random_state=0)


def _regressor():
    from sklearn.linear_model import Ridge
    from sklearn.pipeline import make_pipeline
    from sklearn.preprocessing import StandardScaler

    return make_pipeline(StandardScaler(), Ridge(alpha=1.0))


def heldout_accuracy(
    X: np.ndarray, y: np.ndarray, groups: np.ndarray, folds: int = 5, seed: int = 0
) -> float:
    """Mean episode accuracy of a standardised logistic regression over object-grouped folds."""
    fold_ids = object_folds(groups, folds, seed)
    correct = 0
    for k in range(folds):
        test = fold_ids == k
        train = ~test
        if len(np.unique(y[train])) < 2 or not test.any():
            continue
        model = _classifier().fit(X[train], y[train])
        correct += (model.predict(X[test]) == y[test]).sum()
    return correct / len(y)


def heldout_stiffness(
    X: np.ndarray | None, stiffness: np.ndarray, groups: np.ndarray, folds: int = 5, seed: int = 0
) -> dict[str, float]:
    """Held-out-object stiffness regression: ridge on standardised `X` `(E, F)` predicting log
    stiffness.

    `X=None` predicts each test fold with the training folds' mean log stiffness. Returns the
    Pearson r between true and predicted log stiffness and the MAPE (percent) in N/mm over all
    episodes.
    """
    y = np.log(stiffness)
    fold_ids = object_folds(groups, folds, seed)
    pred = np.empty_like(y)
    for k in range(folds):
        test = fold_ids == k
        if not test.any():
            continue
        train = ~test
        if X is None:
            pred[test] = y[train].mean()
        else:
            model = _regressor().fit(X[train], y[train])
            pred[test] = model.predict(X[test])
    r = float(np.corrcoef(y, pred)[0, 1]) if np.std(pred) > 0 else 0.0
    mape = float(100 * np.mean(np.abs(np.exp(pred) - stiffness) / stiffness))
    return {"pearson_r_log": r, "mape": mape}


# splits whose test sets are whole objects
OBJECT_PROTOCOLS = ("held_out_object", "one_shot", "object_cv")


def split_predictions(
    X: np.ndarray | None,
    ym: np.ndarray,
    yf: np.ndarray,
    stiffness: np.ndarray,
    train: np.ndarray,
    test: np.ndarray,
    boosted: bool = False,
) -> dict[str, np.ndarray]:
    """One split's predictions for its test rows from one feature set `X` `(E, F)` (None: the
    majority class and the constant mean log stiffness of the training rows): "mass", "friction"
    classes and "stiffness" in N/mm; train, test: row indices. boosted: gradient-boosted trees
    (scikit-learn's histogram boosting) in place of the logistic and ridge regressions."""
    classifier, regressor = (
        (_boosted_classifier, _boosted_regressor) if boosted else (_classifier, _regressor)
    )
    out = {}
    for name, y in (("mass", ym), ("friction", yf)):
        # A training set of one class (small datasets, a fold) admits no classifier: predict it.
        if X is None or np.unique(y[train]).size < 2:
            out[name] = np.full(test.size, np.bincount(y[train]).argmax())
        else:
            out[name] = classifier().fit(X[train], y[train]).predict(X[test])
    log_k = np.log(stiffness)
    if X is None:
        log_pred = np.full(test.size, log_k[train].mean())
    else:
        log_pred = regressor().fit(X[train], log_k[train]).predict(X[test])
    out["stiffness"] = np.exp(log_pred)
    return out


def prediction_scores(
    predictions: dict[str, np.ndarray],
    ym: np.ndarray,
    yf: np.ndarray,
    stiffness: np.ndarray,
    test: np.ndarray,
) -> dict[str, float]:
    """The results tables' metrics of predictions for rows `test`."""
    from vitacphys_jax import metrics

    return {
        "mass_acc": metrics.accuracy(ym[test], predictions["mass"]),
        "friction_acc": metrics.accuracy(yf[test], predictions["friction"]),
        "stiffness_pearson_r": metrics.pearson_r(stiffness[test], predictions["stiffness"]),
        "stiffness_mape": metrics.mape(stiffness[test], predictions["stiffness"]),
    }


def split_scores(
    X: np.ndarray | None,
    ym: np.ndarray,
    yf: np.ndarray,
    stiffness: np.ndarray,
    train: np.ndarray,
    test: np.ndarray,
) -> dict[str, float]:
    """One split's scores of one feature set (see `split_predictions`)."""
    predictions = split_predictions(X, ym, yf, stiffness, train, test)
    return prediction_scores(predictions, ym, yf, stiffness, test)


PROBE_FEATURES = ("tactile", "appearance", "baseline", "truth", "tactile_boosted")
BOOSTED = "tactile_boosted"  # the tactile summaries read by gradient-boosted trees


def _split_feature_sets(xt, xa, groups, objects, boosted=False) -> dict[str, np.ndarray | None]:
    """The split probes' feature sets (PROBE_FEATURES) of the rows: "appearance" left out
    without appearance columns, "truth" without the simulator's parameters, "tactile_boosted"
    unless `boosted`."""
    features = dict(zip(PROBE_FEATURES[:3], (xt, xa, None)))
    if xa.shape[-1] == 0:
        del features["appearance"]
    truth = truth_features(objects)
    if truth is not None:
        features["truth"] = np.stack([truth[g] for g in groups])
    if boosted:
        features[BOOSTED] = xt
    return features


def split_probe_rows(
    dataset_dir: str | Path,
    protocol: str = "held_out_object",
    seeds: tuple[int, ...] = (0, 1, 2),
    windows: bool = True,
    ood: str = "exclude",
    folds: int | None = None,
    boosted: bool = False,
) -> dict[str, list[dict]]:
    """The probes on the experiments' splits: {feature set: [scores of each seed]}.

    With protocol "object_cv" and `folds` K, a seed's scores are those of the pooled test rows of
    its K folds (every object once), as the models' are (experiments.cross_validation).

    Feature sets PROBE_FEATURES: "tactile", "appearance" (left out when the objects table has no
    appearance columns), "baseline" (majority class, constant stiffness) and "truth" (the
    simulator's true parameters, `truth_features`; left out for a real rig's table), and with
    `boosted` "tactile_boosted" (the tactile summaries in gradient-boosted trees: what a
    nonlinear reader of the same summaries finds). Rows are assigned by object, so only
    object-level protocols (OBJECT_PROTOCOLS) apply; the split of seed s is the model's
    (`make_split(protocol, objects, ..., s, ood)`).
    """
    from data_pipeline.splits import make_split

    if protocol not in OBJECT_PROTOCOLS:
        raise ValueError(
            f"protocol={protocol!r}: the probe splits by object, use {OBJECT_PROTOCOLS}"
        )
    xt, xa, ym, yf, groups, stiffness = episode_table(dataset_dir, windows)
    objects = read_objects_table(dataset_dir)
    features = _split_feature_sets(xt, xa, groups, objects, boosted)
    if (protocol == "object_cv") != (folds is not None):
        raise ValueError(f"folds={folds!r}: folds are given exactly for protocol 'object_cv'")
    per_seed: dict[str, list[dict]] = {name: [] for name in features}
    for seed in seeds:
        # Rows in place of episodes: an object-level split selects every row of its objects.
        if folds is None:
            splits = [make_split(protocol, objects, groups, seed, ood)]
        else:
            splits = [
                make_split(protocol, objects, groups, seed, ood, fold=f, folds=folds)
                for f in range(folds)
            ]
        test = np.concatenate([s.test for s in splits])
        for name, X in features.items():
            parts = [
                split_predictions(X, ym, yf, stiffness, s.train, s.test, name == BOOSTED)
                for s in splits
            ]
            pooled = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
            per_seed[name].append(prediction_scores(pooled, ym, yf, stiffness, test))
    return per_seed


def split_probe_per_object(
    dataset_dir: str | Path,
    protocol: str = "held_out_object",
    seeds: tuple[int, ...] = (0, 1, 2),
    ood: str = "exclude",
) -> dict[int, dict[str, dict[str, dict]]]:
    """The window probes of `split_probe_rows` scored per test object:
    {seed: {feature set: {object_id: {"windows", "mass_acc", "friction_acc", "stiffness_mape"}}}}
    (the keys of the run records' per-object metrics), from the same fits on the same splits;
    single-split protocols only (not object_cv)."""
    from data_pipeline.splits import make_split
    from vitacphys_jax import metrics

    if protocol not in OBJECT_PROTOCOLS or protocol == "object_cv":
        raise ValueError(f"protocol={protocol!r}: per-object probes need one split per seed")
    xt, xa, ym, yf, groups, stiffness = episode_table(dataset_dir, True)
    objects = read_objects_table(dataset_dir)
    features = _split_feature_sets(xt, xa, groups, objects)
    out: dict[int, dict[str, dict[str, dict]]] = {}
    for seed in seeds:
        split = make_split(protocol, objects, groups, seed, ood)
        test = split.test
        out[seed] = {}
        for name, X in features.items():
            pred = split_predictions(X, ym, yf, stiffness, split.train, test)
            per = {}
            for obj in sorted(set(groups[test])):
                m = groups[test] == obj
                rows = test[m]
                per[str(obj)] = {
                    "windows": int(m.sum()),
                    "mass_acc": metrics.accuracy(ym[rows], pred["mass"][m]),
                    "friction_acc": metrics.accuracy(yf[rows], pred["friction"][m]),
                    "stiffness_mape": metrics.mape(stiffness[rows], pred["stiffness"][m]),
                }
            out[seed][name] = per
    return out


def split_probe(
    dataset_dir: str | Path,
    protocol: str = "held_out_object",
    seeds: tuple[int, ...] = (0, 1, 2),
    windows: bool = True,
    boosted: bool = False,
) -> dict:
    """`split_probe_rows` as {feature set: {metric: (mean, std over seeds)}}."""
    from vitacphys_jax import metrics

    rows = split_probe_rows(dataset_dir, protocol, seeds, windows, boosted=boosted)
    return {name: metrics.aggregate_seeds(r) for name, r in rows.items()}


def probe(dataset_dir: str | Path, folds: int = 5, windows: bool = False) -> dict:
    xt, xa, ym, yf, groups, stiffness = episode_table(dataset_dir, windows)
    result = {"rows": len(ym), "objects": len(np.unique(groups))}
    looks = xa.shape[-1] > 0  # no appearance columns: appearance is not probed (NaN)
    nan = {"pearson_r_log": float("nan"), "mape": float("nan")}
    for name, y in (("mass", ym), ("friction", yf)):
        result[f"{name}_tactile"] = heldout_accuracy(xt, y, groups, folds)
        result[f"{name}_appearance"] = (
            heldout_accuracy(xa, y, groups, folds) if looks else float("nan")
        )
        result[f"{name}_majority"] = float(np.bincount(y).max() / len(y))
    for name, X in (("tactile", xt), ("appearance", xa), ("constant", None)):
        if name == "appearance" and not looks:
            result["stiffness_appearance"] = nan
            continue
        result[f"stiffness_{name}"] = heldout_stiffness(X, stiffness, groups, folds)
    return result


def _finite(x: float) -> float | None:
    """JSON has no NaN: a metric that does not apply (the baseline's r) is null."""
    return None if math.isnan(x) else float(x)


_SPLIT_COLUMNS = ("mass_acc", "friction_acc", "stiffness_pearson_r", "stiffness_mape")


def format_split_table(r: dict, protocol: str, seeds: tuple[int, ...], unit: str) -> str:
    """`split_probe`'s result as the printed table: one row per feature set, mean +- std per
    column. Cells are separated by a space even where a number overflows its width (a
    look-based MAPE can reach 1e12), so that the printout stays readable and splittable."""
    lines = [
        f"{protocol} splits, seeds {list(seeds)}, one row per {unit[:-1]}; mean +- std",
        f"{'features':15s}" + "".join(f" {c:>24s}" for c in _SPLIT_COLUMNS),
    ]
    for name, m in r.items():
        cells = (
            f" {m[c][0]:>15.3f} +- {m[c][1]:<5.3f}" if np.isfinite(m[c][0]) else f" {'-':>24s}"
            for c in _SPLIT_COLUMNS
        )
        lines.append(f"{name:15s}" + "".join(cells))
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        description=(
            "Held-out-object learnability probe (tactile vs appearance; classes and stiffness)."
        )
    )
    parser.add_argument("dataset")
    # --cv-folds: the experiment scripts' spelling of the object-level folds
    parser.add_argument("--folds", "--cv-folds", type=int, default=5)
    parser.add_argument(
        "--windows", action="store_true", help="one row per window, from its 15 sampled maps"
    )
    parser.add_argument(
        "--split",
        choices=OBJECT_PROTOCOLS,
        default=None,
        help="score on this protocol's splits (one per --seeds) instead of object-grouped folds",
    )
    parser.add_argument("--seeds", default="0,1,2", help="split seeds for --split")
    parser.add_argument(
        "--json", default=None, help="with --split: also write the table to this JSON file"
    )
    parser.add_argument(
        "--boosted",
        action="store_true",
        help="with --split: also the tactile summaries in gradient-boosted trees",
    )
    args = parser.parse_args(argv)
    if args.split:
        seeds = tuple(int(x) for x in args.seeds.split(","))
        if len(seeds) < 2:
            parser.error("--split needs at least two --seeds (mean and std over seeds)")
        r = split_probe(args.dataset, args.split, seeds, args.windows, args.boosted)
        print(format_split_table(r, args.split, seeds, "windows" if args.windows else "episodes"))
        if args.json:
            out = {
                "dataset": Path(args.dataset).name,
                "protocol": args.split,
                "seeds": list(seeds),
                "unit": "window" if args.windows else "episode",
                "features": {
                    name: {c: {"mean": _finite(v[0]), "std": _finite(v[1])} for c, v in m.items()}
                    for name, m in r.items()
                },
            }
            Path(args.json).write_text(json.dumps(out, indent=1) + "\n")
        return 0
    r = probe(args.dataset, args.folds, args.windows)
    unit = "windows" if args.windows else "episodes"
    print(f"{r['rows']} {unit} of {r['objects']} objects, {args.folds} object-grouped folds")
    print(f"{'label':10s} {'tactile':>8s} {'appearance':>11s} {'majority':>9s}")
    for name in ("mass", "friction"):
        print(
            f"{name:10s} {r[name + '_tactile']:8.3f} {r[name + '_appearance']:11.3f} "
            f"{r[name + '_majority']:9.3f}"
        )
    print(f"\n{'stiffness':10s} {'tactile':>8s} {'appearance':>11s} {'constant':>9s}")
    for metric, label in (("pearson_r_log", "r (log)"), ("mape", "MAPE %")):
        vals = [r[f"stiffness_{n}"][metric] for n in ("tactile", "appearance", "constant")]
        print(f"{label:10s} {vals[0]:8.3f} {vals[1]:11.3f} {vals[2]:9.3f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
