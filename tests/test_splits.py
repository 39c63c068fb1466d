"""Split rules: held-out-object, one-shot and in-distribution, seeded, with OOD objects reserved."""

import numpy as np
import pytest

from data_pipeline import splits as S

CATEGORY_SIZES = {"cup": 3, "toy": 8, "box": 15, "ball": 4}


def _objects():
    rows = []
    for category, n in CATEGORY_SIZES.items():
        rows += [
            {"object_id": f"{category}{i:02d}", "category": category, "ood_pair": None}
            for i in range(n)
        ]
    rows += [{"object_id": f"twin{k}", "category": "toy", "ood_pair": "p0"} for k in "ab"]
    return rows


def _episodes(objects, per_object=3):
    return [r["object_id"] for r in objects for _ in range(per_object)]


OBJECTS = _objects()
EPISODES = _episodes(OBJECTS)
OOD = {"twina", "twinb"}
CATEGORY = {r["object_id"]: r["category"] for r in OBJECTS}


def test_allocation_closest_to_8_1_1():
    expected = {
        3: (1, 1, 1),
        4: (2, 1, 1),
        8: (6, 1, 1),
        10: (8, 1, 1),
        15: (12, 1, 2),
        20: (16, 2, 2),
    }
    for n, allocation in expected.items():
        assert S.held_out_allocation(n) == allocation
    with pytest.raises(ValueError, match=r"category 'mugs' has 2 object"):
        S.held_out_allocation(2, "mugs")


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_held_out_object_rules(seed):
    split = S.held_out_object_split(OBJECTS, EPISODES, seed)
    train, val, test = map(set, (split.train_objects, split.val_objects, split.test_objects))
    assert not (train & val or train & test or val & test)
    assert train | val | test == {r["object_id"] for r in OBJECTS} - OOD
    for category, n in CATEGORY_SIZES.items():
        counts = tuple(
            sum(CATEGORY[o] == category for o in subset) for subset in (train, val, test)
        )
        assert counts == S.held_out_allocation(n) and counts[1] >= 1 and counts[2] >= 1
    for name, objects in (("train", train), ("val", val), ("test", test)):
        episodes = getattr(split, name)
        assert {EPISODES[i] for i in episodes} == objects
        assert len(episodes) == 3 * len(objects)  # every episode of an object is in its subset


def test_splits_are_seeded_and_ignore_row_order():
    a = S.held_out_object_split(OBJECTS, EPISODES, 3)
    b = S.held_out_object_split(list(reversed(OBJECTS)), EPISODES, 3)
    assert a.test_objects == b.test_objects and np.array_equal(a.test, b.test)
    others = [S.held_out_object_split(OBJECTS, EPISODES, s).test_objects for s in range(4, 8)]
    assert any(o != a.test_objects for o in others)
    for protocol in S.SPLIT_PROTOCOLS:
        x, y = (S.make_split(protocol, OBJECTS, EPISODES, 11) for _ in range(2))
        for name in ("train", "val", "test"):
            np.testing.assert_array_equal(getattr(x, name), getattr(y, name))


def test_one_shot_trains_on_one_object_per_category():
    for seed in range(3):
        split = S.one_shot_split(OBJECTS, EPISODES, seed)
        assert sorted(CATEGORY[o] for o in split.train_objects) == sorted(CATEGORY_SIZES)
        assert set(split.test_objects) == {r["object_id"] for r in OBJECTS} - OOD - set(
            split.train_objects
        )
        assert split.val.size == 0 and not split.val_objects


def test_in_distribution_episode_level():
    split = S.in_distribution_split(OBJECTS, EPISODES, 0)
    n = 3 * sum(CATEGORY_SIZES.values())
    assert (split.train.size, split.val.size, split.test.size) == (
        n - 2 * round(n / 10),
        round(n / 10),
        round(n / 10),
    )
    together = np.concatenate([split.train, split.val, split.test])
    assert np.unique(together).size == together.size == n
    assert not {EPISODES[i] for i in together} & OOD


def test_ood_objects_excluded_or_tested():
    for protocol in S.SPLIT_PROTOCOLS:
        excluded = S.make_split(protocol, OBJECTS, EPISODES, 0)
        tested = S.make_split(protocol, OBJECTS, EPISODES, 0, ood="test")
        assert excluded.ood_objects == tuple(sorted(OOD))
        for name in ("train", "val", "test"):
            assert not {EPISODES[i] for i in getattr(excluded, name)} & OOD
        assert OOD <= {EPISODES[i] for i in tested.test}
        assert not {EPISODES[i] for i in np.concatenate([tested.train, tested.val])} & OOD
    with pytest.raises(ValueError, match="ood="):
        S.make_split("one_shot", OBJECTS, EPISODES, 0, ood="train")


def test_too_small_category_is_an_error_naming_it():
    rows = OBJECTS + [
        {"object_id": "lonely0", "category": "lamp", "ood_pair": None},
        {"object_id": "lonely1", "category": "lamp", "ood_pair": None},
    ]
    with pytest.raises(ValueError, match=r"category 'lamp' has 2 object"):
        S.held_out_object_split(rows, _episodes(rows), 0)


# Object-level cross-validation (ours): every non-OOD object tested once per seed over the folds.


def _cv_folds(seed, folds, rows=OBJECTS, ood="exclude"):
    return [
        S.make_split("object_cv", rows, _episodes(rows), seed, ood, fold=f, folds=folds)
        for f in range(folds)
    ]


def test_the_paper_protocols_keep_their_random_streams():
    # a protocol's index seeds its stream: object_cv comes after the paper's three
    assert S.SPLIT_PROTOCOLS[:3] == ("in_distribution", "held_out_object", "one_shot")
    assert S.SPLIT_PROTOCOLS[3] == S.OBJECT_CV


@pytest.mark.parametrize("seed, folds", [(0, 3), (1, 4), (2, 5), (3, 3)])
def test_object_cv_tests_every_object_once_per_seed_in_stratified_folds(seed, folds):
    splits = _cv_folds(seed, folds)
    non_ood = {r["object_id"] for r in OBJECTS} - OOD
    tested = [o for s in splits for o in s.test_objects]
    assert sorted(tested) == sorted(non_ood)  # each exactly once
    for category, n in CATEGORY_SIZES.items():
        counts = [sum(CATEGORY[o] == category for o in s.test_objects) for s in splits]
        # as even as possible: every fold holds floor(n / K) or ceil(n / K) of the category
        assert sorted(counts) == sorted([n // folds + (i < n % folds) for i in range(folds)])
    sizes = [len(s.test_objects) for s in splits]
    assert max(sizes) - min(sizes) <= 1
    for s in splits:
        train, val, test = map(set, (s.train_objects, s.val_objects, s.test_objects))
        assert not (train & val or train & test or val & test)
        assert train | val | test == non_ood
        assert sorted(CATEGORY[o] for o in val) == sorted(CATEGORY_SIZES)  # one per category
        assert {CATEGORY[o] for o in train} == set(CATEGORY_SIZES)
        assert (s.protocol, s.seed, s.folds) == ("object_cv", seed, folds)
        for name in ("train", "val", "test"):
            episodes = getattr(s, name)
            assert {EPISODES[i] for i in episodes} == set(getattr(s, f"{name}_objects"))
            assert len(episodes) == 3 * len(getattr(s, f"{name}_objects"))
    np.testing.assert_array_equal(
        np.sort(np.concatenate([s.test for s in splits])),
        [i for i, o in enumerate(EPISODES) if o not in OOD],
    )


def test_object_cv_validation_comes_from_the_next_fold_holding_the_category():
    folds = 5
    splits = _cv_folds(7, folds)
    for f, s in enumerate(splits):
        for category in CATEGORY_SIZES:
            (val,) = [o for o in s.val_objects if CATEGORY[o] == category]
            later = [(f + k) % folds for k in range(1, folds)]
            holding = [
                g for g in later if any(CATEGORY[o] == category for o in splits[g].test_objects)
            ]
            assert val in splits[holding[0]].test_objects


def test_object_cv_is_deterministic_seeded_and_ignores_row_order():
    a = _cv_folds(3, 4)
    b = _cv_folds(3, 4, rows=list(reversed(OBJECTS)))
    for x, y in zip(a, b):
        assert (x.test_objects, x.val_objects) == (y.test_objects, y.val_objects)
        # the episode indices follow the order given, and are the same objects' episodes
        assert {_episodes(list(reversed(OBJECTS)))[i] for i in y.test} == set(x.test_objects)
    again = _cv_folds(3, 4)
    for x, y in zip(a, again):
        for name in ("train", "val", "test"):
            np.testing.assert_array_equal(getattr(x, name), getattr(y, name))
    others = [tuple(s.test_objects for s in _cv_folds(seed, 4)) for seed in range(4, 8)]
    assert any(o != tuple(s.test_objects for s in a) for o in others)


def test_object_cv_ood_objects_are_excluded_or_tested_once_in_fold_0():
    for ood in ("exclude", "test"):
        splits = _cv_folds(0, 3, ood=ood)
        for f, s in enumerate(splits):
            assert s.ood_objects == tuple(sorted(OOD))
            assert not OOD & set(s.train_objects + s.val_objects)
            assert (OOD <= set(s.test_objects)) == (ood == "test" and f == 0)
            if not (ood == "test" and f == 0):
                assert not OOD & set(s.test_objects)


def test_object_cv_bad_folds_are_errors_naming_what_is_wrong():
    with pytest.raises(ValueError, match=r"folds=1, expected an int >= 2"):
        S.make_split("object_cv", OBJECTS, EPISODES, 0, fold=0, folds=1)
    with pytest.raises(ValueError, match=r"fold=3, expected an int in \[0, 2\]"):
        S.make_split("object_cv", OBJECTS, EPISODES, 0, fold=3, folds=3)
    # cup has 3 objects: with 2 folds a test fold takes 2 of them, leaving 1
    with pytest.raises(ValueError, match=r"category 'cup' has 3 object.*folds=2.*leave 1"):
        S.make_split("object_cv", OBJECTS, EPISODES, 0, fold=0, folds=2)
    few = [{"object_id": f"o{i}", "category": "c", "ood_pair": None} for i in range(4)]
    with pytest.raises(ValueError, match=r"at least one non-OOD object per fold.*has 4"):
        S.make_split("object_cv", few, _episodes(few), 0, fold=0, folds=5)
    with pytest.raises(ValueError, match=r"only the object_cv protocol has folds"):
        S.make_split("held_out_object", OBJECTS, EPISODES, 0, fold=1, folds=5)
    split = S.make_split("held_out_object", OBJECTS, EPISODES, 0)
    with pytest.raises(ValueError, match=r"folds=None, expected an int >= 2"):
        S.Split(**{**split.__dict__, "protocol": "object_cv"})


# The transfer protocol (Table V): robot teleoperation, matched-action human (H), robot-style (Aug).


def _transfer_episodes(n_tele=10):
    """Ten teleoperation episodes per object (the first flagged), two H and two Aug per ID
    object."""
    ids, embodiment, clean = [], [], []
    for r in OBJECTS:
        for k in range(n_tele):
            ids.append(r["object_id"]), embodiment.append("robot"), clean.append(k != 0)
        if not r.get("ood_pair"):
            for e in ("human", "human", "human-robot-style", "human-robot-style"):
                ids.append(r["object_id"]), embodiment.append(e), clean.append(True)
    return ids, embodiment, np.array(clean)


def test_transfer_split_cuts_each_id_objects_clean_teleoperation_8_to_2():
    ids, emb, clean = _transfer_episodes()
    split = S.transfer_split(OBJECTS, ids, emb, clean, seed=0, sources=("tele",))
    ids_a, emb_a = np.array(ids, dtype=object), np.array(emb, dtype=object)
    for subset in (split.train, split.val, split.test):
        assert set(emb_a[subset]) == {"robot"} and clean[subset].all()
        assert not set(ids_a[subset]) & OOD
    for obj in {r["object_id"] for r in OBJECTS} - OOD:  # 9 clean: 2 test, 1 val, 6 train
        assert [(ids_a[s] == obj).sum() for s in (split.train, split.val, split.test)] == [6, 1, 2]
    ood = S.transfer_ood_test(OBJECTS, ids, emb, clean)
    assert set(ids_a[ood]) == OOD and set(emb_a[ood]) == {"robot"} and clean[ood].all()
    assert ood.size == 9 * len(OOD)


def test_transfer_sources_add_only_to_train_and_keep_the_test_set():
    ids, emb, clean = _transfer_episodes()
    emb_a = np.array(emb, dtype=object)
    base = S.transfer_split(OBJECTS, ids, emb, clean, seed=3, sources=("tele",))
    full = S.transfer_split(OBJECTS, ids, emb, clean, seed=3, sources=("tele", "aug", "h"))
    np.testing.assert_array_equal(base.test, full.test)
    np.testing.assert_array_equal(base.val, full.val)
    added = np.setdiff1d(full.train, base.train)
    assert sorted(set(emb_a[added])) == ["human", "human-robot-style"]
    assert added.size == 4 * len({r["object_id"] for r in OBJECTS} - OOD)
    other = S.transfer_split(OBJECTS, ids, emb, clean, seed=4, sources=("tele",))
    assert not np.array_equal(base.test, other.test)
    with pytest.raises(ValueError, match="holding 'tele'"):
        S.transfer_split(OBJECTS, ids, emb, clean, seed=0, sources=("h",))
    with pytest.raises(ValueError, match="embodiments"):
        S.transfer_split(OBJECTS, ids, ["glove"] * len(ids), clean, seed=0)
