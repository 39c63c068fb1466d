"""Evaluation metrics of the paper ("Metrics"), NumPy on the host.

Classification: accuracy (optionally weighted; the paper's is episode-balanced: each window weighs
1 / windows of its episode) and macro-F1. Stiffness regression, in N/mm: MAE, RMSE, MAPE (percent),
Pearson r, Within-k (percent of windows with |error| / |truth| < k). `table_row` computes one row of
the paper's Table II from predictions and labels; `aggregate_seeds` turns one row per seed into
mean +- sample standard deviation (ddof=1) per column.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

TABLE_COLUMNS = (
    "mass_acc",
    "mass_f1",
    "stiffness_mae",
    "stiffness_rmse",
    "stiffness_mape",
    "stiffness_pearson_r",
    "stiffness_within_10",
    "stiffness_within_20",
    "friction_acc",
    "friction_f1",
)


def _pair(y_true, y_pred, name: str) -> tuple[np.ndarray, np.ndarray]:
    t = np.asarray(y_true).reshape(-1)
    p = np.asarray(y_pred).reshape(-1)
    if t.shape != p.shape:
        raise ValueError(f"{name}: y_true has {t.shape[0]} values, y_pred {p.shape[0]}")
    if t.size == 0:
        raise ValueError(f"{name}: no values")
    return t, p


def accuracy(y_true, y_pred, weights=None) -> float:
    """(Weighted) fraction of y_pred == y_true; weights (N,) >= 0, normalised by their sum."""
    t, p = _pair(y_true, y_pred, "accuracy")
    correct = (t == p).astype(np.float64)
    if weights is None:
        return float(np.mean(correct))
    w = np.asarray(weights, np.float64).reshape(-1)
    if w.shape != t.shape or np.any(w < 0) or not w.sum() > 0:
        raise ValueError("accuracy: weights must be (N,), non-negative, with a positive sum")
    return float(np.sum(w * correct) / np.sum(w))


def macro_f1(y_true, y_pred, num_classes: int = 3) -> float:
    """Unweighted mean over classes of 2 P R / (P + R) (F1 = 0 where P + R = 0).

    Labels must lie in [0, num_classes). The mean runs over the classes present in y_true or
    y_pred (as scikit-learn's f1_score(average="macro")): a class absent from both is not scored.
    """
    t, p = _pair(y_true, y_pred, "macro_f1")
    for name, y in (("y_true", t), ("y_pred", p)):
        if np.any((y < 0) | (y >= num_classes)) or not np.all(y == np.round(y)):
            raise ValueError(f"macro_f1: {name} has labels outside 0..{num_classes - 1}")
    scores = []
    for c in np.union1d(t, p):
        tp = np.sum((p == c) & (t == c))
        fp = np.sum((p == c) & (t != c))
        fn = np.sum((p != c) & (t == c))
        scores.append(0.0 if tp == 0 else 2.0 * tp / (2.0 * tp + fp + fn))
    return float(np.mean(scores))


def mae(y_true, y_pred) -> float:
    t, p = _pair(y_true, y_pred, "mae")
    return float(np.mean(np.abs(p - t)))


def rmse(y_true, y_pred) -> float:
    t, p = _pair(y_true, y_pred, "rmse")
    return float(np.sqrt(np.mean((p - t) ** 2)))


def mape(y_true, y_pred) -> float:
    """Mean absolute percentage error, in percent: 100 mean(|pred - true| / |true|)."""
    t, p = _pair(y_true, y_pred, "mape")
    if np.any(t == 0):
        raise ValueError("mape: y_true contains zeros")
    return float(100.0 * np.mean(np.abs(p - t) / np.abs(t)))


def pearson_r(y_true, y_pred) -> float:
    """Pearson correlation coefficient (NaN if either side is constant)."""
    t, p = _pair(y_true, y_pred, "pearson_r")
    dt, dp = t - t.mean(), p - p.mean()
    denom = np.sqrt(np.sum(dt * dt) * np.sum(dp * dp))
    return float(np.sum(dt * dp) / denom) if denom > 0 else float("nan")


def within(y_true, y_pred, tol: float) -> float:
    """Percent of predictions with |pred - true| / |true| < tol (tol 0.1 is Within-10%)."""
    t, p = _pair(y_true, y_pred, "within")
    if np.any(t == 0):
        raise ValueError("within: y_true contains zeros")
    return float(100.0 * np.mean(np.abs(p - t) / np.abs(t) < tol))


def episode_weights(episode_ids) -> np.ndarray:
    """(N,) float64: each window weighted by 1 / (number of windows of its episode)."""
    ids = np.asarray(episode_ids).reshape(-1)
    _, inverse, counts = np.unique(ids, return_inverse=True, return_counts=True)
    return 1.0 / counts[inverse].astype(np.float64)


def table_row(predictions: Mapping[str, np.ndarray], labels: Mapping[str, np.ndarray]) -> dict:
    """One row of Table II (columns TABLE_COLUMNS) from window-level predictions and labels.

    predictions: "mass_class", "friction_class" (N,) ints, "stiffness" (N,) in N/mm (the eval
      step's output, already de-normalised).
    labels: "mass_class", "friction_class", "stiffness" (N/mm) and "episode" (N,); optionally
      "weight" (N,): windows of weight 0 (padding) are dropped.
    Accuracy is episode-balanced over the kept windows; macro-F1 and the stiffness metrics are
    plain window-level. Leaves with extra leading axes are flattened.
    """
    keep = None
    if "weight" in labels:
        keep = np.asarray(labels["weight"]).reshape(-1) > 0

    def get(source, name):
        x = np.asarray(source[name]).reshape(-1)
        return x if keep is None else x[keep]

    w = episode_weights(get(labels, "episode"))
    row = {}
    for task in ("mass", "friction"):
        t, p = get(labels, f"{task}_class"), get(predictions, f"{task}_class")
        row[f"{task}_acc"] = accuracy(t, p, w)
        row[f"{task}_f1"] = macro_f1(t, p)
    k_true, k_pred = get(labels, "stiffness"), get(predictions, "stiffness")
    row["stiffness_mae"] = mae(k_true, k_pred)
    row["stiffness_rmse"] = rmse(k_true, k_pred)
    row["stiffness_mape"] = mape(k_true, k_pred)
    row["stiffness_pearson_r"] = pearson_r(k_true, k_pred)
    row["stiffness_within_10"] = within(k_true, k_pred, 0.10)
    row["stiffness_within_20"] = within(k_true, k_pred, 0.20)
    return {c: row[c] for c in TABLE_COLUMNS}


def aggregate_seeds(rows: Sequence[Mapping[str, float]]) -> dict[str, tuple[float, float]]:
    """Per column: (mean, sample std with ddof=1) over seeds; std is NaN for a single seed."""
    if not rows:
        raise ValueError("aggregate_seeds: no rows")
    out = {}
    for c in rows[0]:
        values = np.asarray([r[c] for r in rows], np.float64)
        std = float(np.std(values, ddof=1)) if len(values) > 1 else float("nan")
        out[c] = (float(np.mean(values)), std)
    return out
