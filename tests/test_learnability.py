"""The learnability probe's stiffness regression against a closed-form ridge in numpy."""

import numpy as np
import pytest

from data_pipeline import learnability


def _numpy_ridge_probe(X, stiffness, groups, folds, seed, alpha=1.0):
    """Standardise on the training folds, ridge with an unpenalised intercept, in closed form.

    The folds are the probe's own (`object_folds`, tested on its own below): this checks the
    regression and the scores, not the fold assignment.
    """
    y = np.log(stiffness)
    fold = learnability.object_folds(groups, folds, seed)
    pred = np.zeros_like(y)
    for k in range(folds):
        te, tr = fold == k, fold != k
        if X is None:
            pred[te] = y[tr].mean()
            continue
        mu, sd = X[tr].mean(0), X[tr].std(0)
        sd[sd == 0] = 1.0
        z_tr, z_te = (X[tr] - mu) / sd, (X[te] - mu) / sd
        w = np.linalg.solve(
            z_tr.T @ z_tr + alpha * np.eye(X.shape[1]), z_tr.T @ (y[tr] - y[tr].mean())
        )
        pred[te] = y[tr].mean() + z_te @ w
    return np.corrcoef(y, pred)[0, 1], 100 * np.mean(np.abs(np.exp(pred) - stiffness) / stiffness)


@pytest.fixture
def table():
    rng = np.random.default_rng(3)
    n_objects, episodes_per_object = 20, 4
    log_k = rng.uniform(np.log(0.3), np.log(60.0), n_objects)
    groups = np.repeat(np.array([f"obj{i:02d}" for i in range(n_objects)]), episodes_per_object)
    stiffness = np.exp(np.repeat(log_k, episodes_per_object))
    informative = np.log(stiffness)[:, None] * np.array([[1.0, -0.5]]) + rng.normal(
        0, 0.4, (len(groups), 2)
    )
    X = np.concatenate([informative, rng.normal(size=(len(groups), 3))], axis=1)
    return X, stiffness, groups


@pytest.mark.parametrize("with_features", [True, False])
def test_stiffness_probe_matches_closed_form_ridge(table, with_features):
    X, stiffness, groups = table
    X = X if with_features else None
    got = learnability.heldout_stiffness(X, stiffness, groups, folds=5, seed=1)
    r, mape = _numpy_ridge_probe(X, stiffness, groups, folds=5, seed=1)
    np.testing.assert_allclose(got["pearson_r_log"], r, rtol=1e-9)
    np.testing.assert_allclose(got["mape"], mape, rtol=1e-9)


def test_informative_features_beat_the_constant(table):
    X, stiffness, groups = table
    probe = learnability.heldout_stiffness(X, stiffness, groups, folds=5, seed=0)
    constant = learnability.heldout_stiffness(None, stiffness, groups, folds=5, seed=0)
    assert probe["pearson_r_log"] > 0.9
    assert probe["mape"] < constant["mape"] / 2


def test_folds_keep_each_object_whole(table):
    _, _, groups = table
    fold = learnability.object_folds(groups, 5, seed=2)
    for g in np.unique(groups):
        assert len(np.unique(fold[groups == g])) == 1
    assert sorted(np.bincount(fold)) == [16] * 5


def test_truth_features_are_the_simulators_parameters_per_object():
    rows = [
        {
            "object_id": "cup",
            "sim_mass_g": 20.0,
            "sim_stiffness_n_per_mm": 0.5,
            "sim_friction": 0.4,
        },
        {
            "object_id": "can",
            "sim_mass_g": 400.0,
            "sim_stiffness_n_per_mm": 80.0,
            "sim_friction": 0.3,
        },
    ]
    truth = learnability.truth_features(rows)
    np.testing.assert_allclose(truth["cup"], [np.log(20.0), np.log(0.5), 0.4])
    np.testing.assert_allclose(truth["can"], [np.log(400.0), np.log(80.0), 0.3])
    xt, xa = np.zeros((3, 2)), np.zeros((3, 0))
    sets = learnability._split_feature_sets(xt, xa, np.array(["can", "cup", "can"]), rows)
    assert list(sets) == ["tactile", "baseline", "truth"]  # no appearance columns
    np.testing.assert_allclose(sets["truth"], np.stack([truth["can"], truth["cup"], truth["can"]]))
    # a real rig's table has no simulator: no truth row
    real = [{k: v for k, v in r.items() if k != "sim_friction"} for r in rows]
    assert learnability.truth_features(real) is None
    assert "truth" not in learnability._split_feature_sets(xt, xa, np.array(["cup"]), real)


def test_the_boosted_probe_reads_what_a_linear_one_cannot():
    """Labels set by the sign of x0 * x1 (no linear boundary): the boosted trees read them on
    held-out rows, the logistic regression stays near chance."""
    rng = np.random.default_rng(0)
    X = rng.uniform(-1, 1, (600, 3))
    y = (X[:, 0] * X[:, 1] > 0).astype(int)
    stiffness = np.exp(np.abs(X[:, 0] + X[:, 1]))  # |x0 + x1| also has no linear fit in X
    train, test = np.arange(400), np.arange(400, 600)
    linear = learnability.split_predictions(X, y, y, stiffness, train, test)
    boosted = learnability.split_predictions(X, y, y, stiffness, train, test, boosted=True)
    assert np.mean(linear["friction"] == y[test]) < 0.65
    assert np.mean(boosted["friction"] == y[test]) > 0.9
    err = {k: np.mean(np.abs(np.log(p["stiffness"]) - np.log(stiffness[test])))
           for k, p in (("linear", linear), ("boosted", boosted))}
    assert err["boosted"] < 0.5 * err["linear"]
