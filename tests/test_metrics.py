"""Metrics against scikit-learn and SciPy, and the Table II row against composed references."""

import numpy as np
import pytest
import scipy.stats
from sklearn import metrics as skm

from vitacphys_jax import metrics


@pytest.fixture(scope="module")
def data():
    rng = np.random.default_rng(0)
    n = 200
    episode = rng.integers(0, 23, size=n)
    y_true = rng.integers(0, 3, size=n)
    y_pred = np.where(rng.random(n) < 0.6, y_true, rng.integers(0, 3, size=n))
    k_true = np.exp(rng.normal(0.0, 0.7, size=n))
    k_pred = k_true * np.exp(rng.normal(0.0, 0.15, size=n))
    return episode, y_true, y_pred, k_true, k_pred


def test_classification_metrics_match_sklearn(data):
    episode, y_true, y_pred, _, _ = data
    w = metrics.episode_weights(episode)
    assert metrics.accuracy(y_true, y_pred) == pytest.approx(skm.accuracy_score(y_true, y_pred))
    assert metrics.accuracy(y_true, y_pred, w) == pytest.approx(
        skm.accuracy_score(y_true, y_pred, sample_weight=w)
    )
    assert metrics.macro_f1(y_true, y_pred) == pytest.approx(
        skm.f1_score(y_true, y_pred, average="macro")
    )
    # a class missing from both sides is not scored (as scikit-learn's default)
    t2, p2 = np.array([0, 0, 2, 2, 2]), np.array([0, 2, 2, 2, 0])
    assert metrics.macro_f1(t2, p2) == pytest.approx(skm.f1_score(t2, p2, average="macro"))
    # a class predicted but never true scores 0
    t3, p3 = np.array([0, 0, 1]), np.array([0, 2, 1])
    assert metrics.macro_f1(t3, p3) == pytest.approx(
        skm.f1_score(t3, p3, average="macro", zero_division=0)
    )
    with pytest.raises(ValueError, match="labels outside"):
        metrics.macro_f1(np.array([0, 3]), np.array([0, 1]))


def test_episode_weights_hand_example():
    w = metrics.episode_weights(np.array([5, 5, 7, 5, 9, 9]))
    np.testing.assert_allclose(w, [1 / 3, 1 / 3, 1.0, 1 / 3, 0.5, 0.5])


def test_regression_metrics_match_sklearn_and_scipy(data):
    _, _, _, k_true, k_pred = data
    assert metrics.mae(k_true, k_pred) == pytest.approx(skm.mean_absolute_error(k_true, k_pred))
    assert metrics.rmse(k_true, k_pred) == pytest.approx(
        np.sqrt(skm.mean_squared_error(k_true, k_pred))
    )
    assert metrics.mape(k_true, k_pred) == pytest.approx(
        100 * skm.mean_absolute_percentage_error(k_true, k_pred)
    )
    assert metrics.pearson_r(k_true, k_pred) == pytest.approx(
        scipy.stats.pearsonr(k_true, k_pred).statistic
    )


def test_within_hand_example():
    t = np.array([1.0, 2.0, 4.0, 10.0, 5.0])
    p = np.array([1.05, 2.3, 3.0, 10.0, 5.99])  # relative errors 5%, 15%, 25%, 0%, 19.8%
    assert metrics.within(t, p, 0.10) == pytest.approx(40.0)
    assert metrics.within(t, p, 0.20) == pytest.approx(80.0)


def test_table_row_composes_the_paper_metrics(data):
    episode, y_true, y_pred, k_true, k_pred = data
    weight = np.ones(len(episode))
    weight[-10:] = 0.0  # padding windows are dropped
    keep = weight > 0
    labels = {
        "mass_class": y_true,
        "friction_class": y_pred[::-1].copy(),
        "stiffness": k_true,
        "episode": episode,
        "weight": weight,
    }
    preds = {"mass_class": y_pred, "friction_class": y_true[::-1].copy(), "stiffness": k_pred}
    row = metrics.table_row(preds, labels)
    assert tuple(row) == metrics.TABLE_COLUMNS
    w = metrics.episode_weights(episode[keep])
    assert row["mass_acc"] == pytest.approx(
        skm.accuracy_score(y_true[keep], y_pred[keep], sample_weight=w)
    )
    assert row["friction_f1"] == pytest.approx(
        skm.f1_score(y_pred[::-1][keep], y_true[::-1][keep], average="macro")
    )
    assert row["stiffness_mape"] == pytest.approx(
        100 * skm.mean_absolute_percentage_error(k_true[keep], k_pred[keep])
    )
    rel = np.abs(k_pred[keep] - k_true[keep]) / k_true[keep]
    assert row["stiffness_within_20"] == pytest.approx(100 * np.mean(rel < 0.2))


def test_aggregate_seeds_mean_and_sample_std():
    rows = [{"a": 1.0, "b": 0.5}, {"a": 2.0, "b": 0.7}, {"a": 4.0, "b": 0.6}]
    agg = metrics.aggregate_seeds(rows)
    assert agg["a"][0] == pytest.approx(7 / 3)
    assert agg["a"][1] == pytest.approx(scipy.stats.tstd([1.0, 2.0, 4.0]))  # ddof=1
    assert np.isnan(metrics.aggregate_seeds(rows[:1])["b"][1])
