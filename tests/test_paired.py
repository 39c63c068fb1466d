"""Per-object scores, paired per-object differences with their t interval, and how the findings
use them for rows of the object-level cross-validation (no training here)."""

import json

import numpy as np
import pytest
from scipy import stats
from sklearn import metrics as skm

from experiments import cross_validation, findings, paired
from experiments.paper_reference import TABLE_III, reference_row
from experiments.variants import TABLE3_ROWS


def test_object_scores_match_an_independent_computation():
    rng = np.random.default_rng(0)
    n = 60
    obj = rng.choice(["a", "b", "c"], n)
    episode = np.array([{"a": 0, "b": 2, "c": 4}[o] for o in obj]) + rng.integers(0, 2, n)
    labels = {
        "mass_class": rng.integers(0, 3, n),
        "friction_class": rng.integers(0, 3, n),
        "stiffness": rng.uniform(0.5, 5.0, n),
        "episode": episode,
    }
    preds = {
        "mass_class": rng.integers(0, 3, n),
        "friction_class": rng.integers(0, 3, n),
        "stiffness": rng.uniform(0.5, 5.0, n),
    }
    got = paired.object_scores(preds, labels, obj)
    assert list(got) == ["a", "b", "c"]
    for o in "abc":
        m = obj == o
        eps, counts = np.unique(episode[m], return_counts=True)
        w = 1.0 / counts[np.searchsorted(eps, episode[m])]
        for task in ("mass", "friction"):
            want = skm.accuracy_score(
                labels[f"{task}_class"][m], preds[f"{task}_class"][m], sample_weight=w
            )
            assert got[o][f"{task}_acc"] == pytest.approx(want)
        want = 100 * skm.mean_absolute_percentage_error(
            labels["stiffness"][m], preds["stiffness"][m]
        )
        assert got[o]["stiffness_mape"] == pytest.approx(want)
        assert (got[o]["windows"], got[o]["episodes"]) == (m.sum(), eps.size)
    # hand-worked: one object, episode 0 has 1 window (right), episode 1 has 3 (one right):
    # episode-balanced accuracy (1 + 1/3) / 2 = 2/3, not the window fraction 2/4
    one = paired.object_scores(
        {"mass_class": [1, 1, 0, 0], "friction_class": [0] * 4, "stiffness": [2.0, 1, 1, 1]},
        {
            "mass_class": [1, 1, 1, 1],
            "friction_class": [0] * 4,
            "stiffness": [1.0, 1, 1, 1],
            "episode": [0, 1, 1, 1],
        },
        ["x"] * 4,
    )["x"]
    assert one["mass_acc"] == pytest.approx(2 / 3) and one["friction_acc"] == 1.0
    assert one["stiffness_mape"] == pytest.approx(25.0)  # (100 + 0 + 0 + 0) / 4
    with pytest.raises(ValueError, match="episode has 3 values, object_ids 4"):
        paired.object_scores(preds, {**labels, "episode": [0, 1, 2]}, ["x"] * 4)


def test_paired_difference_is_the_t_interval_of_the_per_object_differences():
    # hand-worked: differences 1, 2, 3, 4: mean 2.5, sd sqrt(5/3), t(0.975, 3) = 3.182446
    a = {"o1": 1.0, "o2": 2.0, "o3": 3.0, "o4": 4.0}
    b = dict.fromkeys(a, 0.0)
    p = paired.paired_difference(a, b, "mass_acc")
    half = 3.182446305284263 * np.sqrt(5 / 3) / 2
    assert p["mean"] == pytest.approx(2.5)
    assert (p["low"], p["high"]) == (pytest.approx(2.5 - half), pytest.approx(2.5 + half))
    assert p["resolved"] and (p["favours_first"], p["favours_second"], p["ties"]) == (4, 0, 0)
    # against scipy's paired t test on random scores
    rng = np.random.default_rng(1)
    ids = [f"o{i}" for i in range(25)]
    x, y = rng.uniform(0, 1, 25), rng.uniform(0, 1, 25)
    y[:3] = x[:3]  # three ties
    p = paired.paired_difference(dict(zip(ids, x)), dict(zip(ids, y)), "stiffness_mape")
    ci = stats.ttest_rel(x, y).confidence_interval(0.95)
    assert (p["low"], p["high"]) == (pytest.approx(ci.low), pytest.approx(ci.high))
    assert p["mean"] == pytest.approx(np.mean(x - y)) and p["objects"] == 25
    # lower is better for MAPE: an object favours the first row where its error is smaller
    assert p["favours_first"] == np.sum(x < y) and p["favours_second"] == np.sum(x > y)
    assert p["ties"] == 3
    assert p["resolved"] == (ci.low > 0 or ci.high < 0)


def test_paired_difference_edge_cases_and_bad_input():
    same = {"o1": 0.5, "o2": 0.25}
    p = paired.paired_difference(same, same, "mass_acc")
    assert p["mean"] == 0 and p["low"] == p["high"] == 0 and not p["resolved"]
    assert p["ties"] == 2
    shifted = paired.paired_difference({"o1": 0.75, "o2": 0.5}, same, "mass_acc")
    assert shifted["low"] == pytest.approx(0.25) and shifted["resolved"]  # no spread, not 0
    single = paired.paired_difference({"o1": 1.0}, {"o1": 0.0}, "mass_acc")
    assert np.isnan(single["low"]) and not single["resolved"]
    assert "no interval" in paired.describe(single)
    with pytest.raises(ValueError, match=r"other objects \(only the first: \['o2'\]"):
        paired.paired_difference(same, {"o1": 0.5}, "mass_acc")
    with pytest.raises(ValueError, match="metric='loss'"):
        paired.paired_difference(same, same, "loss")


def _write_model(folder, model, per_object):
    folder.mkdir(parents=True, exist_ok=True)
    (folder / f"metrics_seed{model}.json").write_text(json.dumps({"per_object": per_object}))


def _scores(mass):
    return {"mass_acc": mass, "friction_acc": 1.0, "stiffness_mape": 10.0}


def test_load_per_object_groups_the_folds_of_each_seed_and_averages_over_seeds(tmp_path):
    # seeds 0 and 1 with 2 folds: models 0, 1 (seed 0) and 2, 3 (seed 1)
    row = {"seeds": [0, 1], "cv": {"folds": 2, "models": [0, 1, 2, 3]}}
    _write_model(tmp_path, 0, {"a": _scores(1.0)})
    _write_model(tmp_path, 1, {"b": _scores(0.0)})
    _write_model(tmp_path, 2, {"b": _scores(0.5)})
    _write_model(tmp_path, 3, {"a": _scores(0.5)})
    per_object = paired.load_per_object(tmp_path, row)
    assert sorted(per_object) == ["a", "b"] and sorted(per_object["a"]) == [0, 1]
    assert paired.mean_over_seeds(per_object, "mass_acc") == {"a": 0.75, "b": 0.25}
    _write_model(tmp_path, 3, {"b": _scores(0.5)})
    with pytest.raises(ValueError, match=r"object 'b' is tested twice in split seed 1"):
        paired.load_per_object(tmp_path, row)
    (tmp_path / "metrics_seed3.json").write_text(json.dumps({"test": {}}))
    assert paired.load_per_object(tmp_path, row) is None  # a record from before per-object scores


def test_model_seeds_map_to_split_seeds_and_folds():
    assert cross_validation.model_seeds([0, 1], None) == [0, 1]
    assert cross_validation.model_seeds([2, 3], 3) == [6, 7, 8, 9, 10, 11]
    assert [cross_validation.seed_and_fold(m, 3) for m in (6, 8, 10)] == [(2, 0), (2, 2), (3, 1)]


def test_cv_rows_keep_the_papers_held_out_rows_labelled_as_such():
    (row,) = cross_validation.cv_rows(tuple(r for r in TABLE3_ROWS if r.key == "no_text"), 5)
    assert row.protocol == "object_cv" and row.label == "w/o text (object-level CV)"
    assert row.paper.mean == TABLE_III["no_text"].mean
    assert row.paper.table == "Table III, for its held-out-object protocol"
    assert reference_row("object_cv", "no_text") == TABLE_III["no_text"]
    assert cross_validation.cv_rows(TABLE3_ROWS, None) == TABLE3_ROWS
    assert cross_validation.payload_entry("object_cv", 5) == {"cv_folds": 5}
    assert cross_validation.payload_entry("held_out_object", None) == {}


def _row(protocol, ablation, mass, objects=None, folds=2):
    payload = {"seeds": [0], "protocol": protocol, "model.ablation": ablation}
    if protocol == "object_cv":
        payload["cv_folds"] = folds
    return {
        "protocol": protocol,
        "ablation": ablation,
        "head": "ordinal",
        "weighting": "gradnorm",
        "mean": {"mass_acc": mass, "stiffness_mape": 10.0, "friction_acc": 0.9},
        "std": {"mass_acc": 0.01, "stiffness_mape": 1.0, "friction_acc": 0.01},
        "payload_flat": payload,
        "source": f"{protocol}/{ablation}",
        "objects": objects,
    }


def _objects(mass_by_object):
    return {o: {0: _scores(m)} for o, m in mass_by_object.items()}


def test_findings_pair_cv_rows_with_each_other_and_report_the_paired_interval():
    ours = _objects({"a": 0.9, "b": 0.8, "c": 1.0, "d": 0.7})
    theirs = _objects({"a": 0.5, "b": 0.5, "c": 0.6, "d": 0.4})
    rows = [
        _row("object_cv", "none", 0.85, ours),
        _row("object_cv", "no_text", 0.52, theirs),
        _row("held_out_object", "none", 0.8),
        _row("held_out_object", "no_text", 0.9),
    ]
    found = {f["key"]: f for f in findings.evaluate_findings(rows)}
    pairs = found["text_helps_mass_stiffness"]["ours"]
    assert [(o["better"], o["worse"]) for o in pairs] == [
        ("object_cv/none", "object_cv/no_text"),
        ("held_out_object/none", "held_out_object/no_text"),
    ]
    cv, held = pairs
    mass = cv["comparison"]["mass_acc"]["paired"]
    d = np.array([0.4, 0.3, 0.4, 0.3])
    ci = stats.ttest_1samp(d, 0.0).confidence_interval(0.95)
    assert mass["mean"] == pytest.approx(d.mean()) and mass["low"] == pytest.approx(ci.low)
    assert mass["resolved"] and mass["favours_first"] == 4
    assert not cv["comparison"]["stiffness_mape"]["paired"]["resolved"]  # all equal: 0 in CI
    assert all("paired" not in c for c in held["comparison"].values())
    # a CV row never pairs with a held-out one, nor with rows of another fold count
    other = _row("object_cv", "no_text", 0.5, theirs, folds=3)
    found = {f["key"]: f for f in findings.evaluate_findings([rows[0], rows[3], other])}
    assert found["text_helps_mass_stiffness"]["ours"] == []
    # the protocol findings take no CV row
    assert found["held_out_harder"]["ours"] == [] and found["one_shot_hardest"]["ours"] == []
