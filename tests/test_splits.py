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
