"""Label ontology: exact 1-D k-means against scikit-learn, classes, quantile bins, ontology.json."""

import json

import jax.numpy as jnp
import numpy as np
import pytest
from sklearn.cluster import KMeans

from data_pipeline import ontology as data_ontology
from data_pipeline.dataset_format import DatasetError, write_objects_table
from vitacphys_jax import ontology as O


def _inertia(x, centroids):
    labels = np.argmin(np.abs(x[:, None] - centroids[None, :]), axis=1)
    return float(sum(((x[labels == i] - c) ** 2).sum() for i, c in enumerate(centroids)))


def test_kmeans_hand_worked():
    c = O.kmeans_1d([100.0, 1, 11, 2, 12, 3, 101, 10])
    np.testing.assert_allclose(c, [2.0, 11.0, 100.5])
    np.testing.assert_allclose(O.midpoints(c), [6.5, 55.75])


@pytest.mark.parametrize("trial", range(4))
def test_kmeans_boundaries_match_sklearn_for_every_seed(trial):
    rng = np.random.default_rng(trial)
    x = np.exp(rng.normal(5, 1, 60))  # skewed, like masses in grams
    ours = O.midpoints(O.kmeans_1d(x))
    np.testing.assert_array_equal(ours, O.midpoints(O.kmeans_1d(rng.permutation(x))))
    for seed in range(3):
        km = KMeans(n_clusters=3, n_init=100, random_state=seed, tol=0).fit(x[:, None])
        np.testing.assert_allclose(
            ours, O.midpoints(np.sort(km.cluster_centers_.ravel())), rtol=1e-9
        )


def test_kmeans_is_never_worse_than_a_single_lloyd_run():
    rng = np.random.default_rng(7)
    x = np.exp(rng.normal(0, 1, 60))
    best = _inertia(x, O.kmeans_1d(x))
    for seed in range(10):
        km = KMeans(n_clusters=3, n_init=1, random_state=seed).fit(x[:, None])
        assert best <= _inertia(x, np.sort(km.cluster_centers_.ravel())) + 1e-9


def test_classify_boundaries_and_backends():
    b = [1.0, 3.0]
    np.testing.assert_array_equal(
        O.classify(np.array([0.5, 1.0, 2.9, 3.0, 7.0]), b), [0, 1, 1, 2, 2]
    )
    np.testing.assert_array_equal(np.asarray(O.classify(jnp.array([[0.5, 3.5]]), b)), [[0, 2]])
    assert O.classify(np.array(2.0), b) == 1


def test_stiffness_quantile_bins_hold_a_tenth_each():
    rng = np.random.default_rng(3)
    x = np.exp(rng.normal(0, 1.5, 200))
    edges = O.quantile_edges(x)
    assert edges.shape == (9,) and np.all(np.diff(edges) > 0)
    counts = np.bincount(O.classify(x, edges), minlength=10)
    assert counts.tolist() == [20] * 10


def test_ontology_validation_and_round_trip():
    rng = np.random.default_rng(4)
    onto = O.fit_ontology(
        rng.uniform(5, 900, 30), rng.uniform(0.2, 1.5, 30), rng.uniform(0.1, 20, 30)
    )
    assert O.Ontology.from_dict(json.loads(json.dumps(onto.to_dict()))) == onto
    with pytest.raises(ValueError, match="between centroids"):
        O.Ontology((1.0, 2.0, 3.0), (2.5, 2.6), (1.0, 2.0, 3.0), (1.5, 2.5), tuple(range(9)), 3)
    with pytest.raises(ValueError, match="distinct"):
        O.kmeans_1d([1.0, 1.0, 2.0])


def _rows(n, seed):
    rng = np.random.default_rng(seed)
    return [
        {
            "object_id": f"o{i}",
            "name": f"o{i}",
            "category": "c",
            "mass_g_mean": float(rng.uniform(5, 900)),
            "mass_g_std": 0.1,
            "stiffness_n_per_mm_mean": float(rng.uniform(0.1, 20)),
            "stiffness_n_per_mm_std": 0.1,
            "friction_mean": float(rng.uniform(0.2, 1.5)),
            "friction_std": 0.01,
        }
        for i in range(n)
    ]


def test_ontology_file_written_once_and_stale_detected(tmp_path):
    rows = _rows(20, 0)
    write_objects_table(tmp_path, rows)
    assert data_ontology.main([str(tmp_path)]) == 0
    onto = data_ontology.read_ontology(tmp_path)
    expected = O.midpoints(O.kmeans_1d([r["mass_g_mean"] for r in rows]))
    np.testing.assert_allclose(onto.mass_boundaries, expected)
    assert data_ontology.write_ontology(tmp_path) == onto  # present and current: kept, not refitted
    write_objects_table(tmp_path, _rows(20, 1))
    with pytest.raises(DatasetError, match="different objects.csv"):
        data_ontology.read_ontology(tmp_path)
    assert data_ontology.main([str(tmp_path)]) == 1
    assert data_ontology.main([str(tmp_path), "--refit"]) == 0
    assert data_ontology.read_ontology(tmp_path) != onto
