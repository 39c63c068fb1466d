"""Seeded data splits for the paper's three evaluation protocols ("Evaluation Protocol"), and ours.

- in_distribution: episodes of all objects shuffled and cut ~8:1:1 (an object's episodes may land
  in every subset);
- held_out_object: within each category, objects are allocated to train / val / test by the
  integer allocation closest to 8:1:1 with at least one object in each subset;
- one_shot: one random object per category trains; every other object is tested (no val);
- transfer (Table V, human-to-robot): per seed, each in-distribution robot object's clean
  teleoperation episodes are cut 8:2 into train and test, and one training episode per object
  (where it has at least three) moves to validation; matched-action human (H) and robot-style
  (Aug) episodes of those objects join train when the row uses them. Test holds the ID episodes;
  `transfer_ood_test` gives every OOD object's clean teleoperation episodes (the paper's OOD
  set). Flagged (not clean) demonstrations are in no subset: they are never trained on.
- object_cv (ours, not the paper's): object-level K-fold cross-validation. Each category's objects
  (sorted by id, shuffled by the seed) are dealt round-robin into K folds, the dealing going on
  from one category to the next, so that each category is spread over the folds as evenly as
  possible (counts differ by at most one) and so are the folds' sizes. Fold f is the test set;
  validation takes one object per category from the folds after f (f+1, f+2, ... mod K: the first
  that holds one of the category, its first-dealt object), so model selection stays possible;
  every other object trains. Over the K folds of a seed every non-OOD object is tested once.

Objects with an `ood_pair` tag are reserved for the out-of-distribution evaluation: with
`ood="exclude"` (default) they are in no subset, with `ood="test"` all their episodes join test
(under object_cv, the test set of fold 0 only, so that a seed's folds test every object once).
The same (protocol, seed, objects, episodes) always gives the same split; objects are sorted by id
before any random choice, so the row order of objects.csv does not matter.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import numpy as np

OBJECT_CV = "object_cv"
# object_cv last: a protocol's index seeds its random stream, so the others' splits stay as they
# were
SPLIT_PROTOCOLS = ("in_distribution", "held_out_object", "one_shot", OBJECT_CV)
# Table V's protocol splits robot datasets by episode source (`transfer_split`), not by make_split;
# last, for the same reason as object_cv.
TRANSFER = "transfer"
ALL_PROTOCOLS = SPLIT_PROTOCOLS + (TRANSFER,)
# Episode sources of the transfer protocol, by the episodes' `embodiment` attribute.
TRANSFER_SOURCE_OF = {"robot": "tele", "human": "h", "human-robot-style": "aug"}
DEFAULT_FOLDS = 5
OOD_MODES = ("exclude", "test")
RATIO = (0.8, 0.1, 0.1)


@dataclasses.dataclass(frozen=True)
class Split:
    """Episode indices (sorted int64 arrays) and object ids (sorted tuples) per subset; `fold` of
    `folds` for object_cv (None for the other protocols)."""

    protocol: str
    seed: int
    train: np.ndarray
    val: np.ndarray
    test: np.ndarray
    train_objects: tuple[str, ...]
    val_objects: tuple[str, ...]
    test_objects: tuple[str, ...]
    ood_objects: tuple[str, ...]
    fold: int | None = None
    folds: int | None = None

    def __post_init__(self):
        if self.protocol not in ALL_PROTOCOLS:
            raise ValueError(f"protocol={self.protocol!r}, expected one of {ALL_PROTOCOLS}")
        if self.protocol == OBJECT_CV:
            _check_fold(self.fold, self.folds)
        elif self.fold is not None or self.folds is not None:
            raise ValueError(
                f"fold={self.fold!r}, folds={self.folds!r}: only the {OBJECT_CV} protocol has folds"
            )

    def summary(self) -> dict:
        return {
            name: {
                "episodes": int(getattr(self, name).size),
                "objects": len(getattr(self, f"{name}_objects")),
            }
            for name in ("train", "val", "test")
        }


def _check_fold(fold, folds) -> None:
    if isinstance(folds, bool) or not isinstance(folds, int) or folds < 2:
        raise ValueError(f"folds={folds!r}, expected an int >= 2 (object-level cross-validation)")
    if isinstance(fold, bool) or not isinstance(fold, int) or not 0 <= fold < folds:
        raise ValueError(f"fold={fold!r}, expected an int in [0, {folds - 1}] (folds={folds})")


def held_out_allocation(n_objects: int, category: str = "?") -> tuple[int, int, int]:
    """(train, val, test) object counts closest to 8:1:1, each >= 1 (squared error; ties: more test,
    then more train). Raises ValueError naming the category when it has fewer than three objects."""
    if n_objects < 3:
        raise ValueError(
            f"category {category!r} has {n_objects} object(s); "
            "the held-out-object split needs at least 3 "
            "(one each for train, validation and test)"
        )
    target = np.asarray(RATIO) * n_objects
    best = None
    for n_val in range(1, n_objects - 1):
        for n_test in range(1, n_objects - n_val):
            n_train = n_objects - n_val - n_test
            err = float(np.sum((np.array([n_train, n_val, n_test]) - target) ** 2))
            key = (round(err, 9), -n_test, -n_train)
            if best is None or key < best[0]:
                best = (key, (n_train, n_val, n_test))
    return best[1]


def _rng(protocol: str, seed: int) -> np.random.Generator:
    return np.random.default_rng([int(seed), ALL_PROTOCOLS.index(protocol)])


def _prepare(objects: Sequence[dict], episode_object_ids: Sequence[str], ood: str):
    if ood not in OOD_MODES:
        raise ValueError(f"ood={ood!r}, expected one of {OOD_MODES}")
    ids = [r["object_id"] for r in objects]
    if len(set(ids)) != len(ids):
        raise ValueError("objects contain duplicate object_id values")
    unknown = sorted(set(episode_object_ids) - set(ids))
    if unknown:
        raise ValueError(f"episodes refer to objects not in the objects table: {unknown[:5]}")
    ood_ids = sorted(r["object_id"] for r in objects if r.get("ood_pair"))
    by_category: dict[str, list[str]] = {}
    for r in sorted(objects, key=lambda r: r["object_id"]):
        if not r.get("ood_pair"):
            by_category.setdefault(r["category"], []).append(r["object_id"])
    episode_object_ids = np.asarray(list(episode_object_ids), dtype=object)
    return by_category, ood_ids, episode_object_ids


def _episodes_of(episode_object_ids: np.ndarray, object_ids) -> np.ndarray:
    wanted = set(object_ids)
    return np.array([i for i, o in enumerate(episode_object_ids) if o in wanted], dtype=np.int64)


def _finish(
    protocol, seed, train_ids, val_ids, test_ids, ood_ids, episode_object_ids, ood, **folds
) -> Split:
    if ood == "test":
        test_ids = list(test_ids) + list(ood_ids)
    return Split(
        protocol=protocol,
        seed=int(seed),
        train=_episodes_of(episode_object_ids, train_ids),
        val=_episodes_of(episode_object_ids, val_ids),
        test=_episodes_of(episode_object_ids, test_ids),
        train_objects=tuple(sorted(train_ids)),
        val_objects=tuple(sorted(val_ids)),
        test_objects=tuple(sorted(test_ids)),
        ood_objects=tuple(ood_ids),
        **folds,
    )


def held_out_object_split(objects, episode_object_ids, seed: int, ood: str = "exclude") -> Split:
    """Object-level split within each category (see `held_out_allocation`)."""
    by_category, ood_ids, episode_objects = _prepare(objects, episode_object_ids, ood)
    allocations = {c: held_out_allocation(len(ids), c) for c, ids in sorted(by_category.items())}
    rng = _rng("held_out_object", seed)
    train, val, test = [], [], []
    for category in sorted(by_category):
        _, n_val, n_test = allocations[category]  # training takes the rest
        ids = by_category[category]
        shuffled = [ids[i] for i in rng.permutation(len(ids))]
        test += shuffled[:n_test]
        val += shuffled[n_test : n_test + n_val]
        train += shuffled[n_test + n_val :]
    return _finish("held_out_object", seed, train, val, test, ood_ids, episode_objects, ood)


def one_shot_split(objects, episode_object_ids, seed: int, ood: str = "exclude") -> Split:
    """One random object per category trains; all other objects are tested; val is empty."""
    by_category, ood_ids, episode_objects = _prepare(objects, episode_object_ids, ood)
    rng = _rng("one_shot", seed)
    train, test = [], []
    for category in sorted(by_category):
        ids = by_category[category]
        if len(ids) < 2:
            raise ValueError(
                f"category {category!r} has {len(ids)} object(s); one-shot needs at least 2"
            )
        pick = int(rng.integers(len(ids)))
        train.append(ids[pick])
        test += [o for i, o in enumerate(ids) if i != pick]
    return _finish("one_shot", seed, train, [], test, ood_ids, episode_objects, ood)


def in_distribution_split(objects, episode_object_ids, seed: int, ood: str = "exclude") -> Split:
    """Episode-level split of the non-OOD episodes: round(N/10) val, round(N/10) test (>= 1 each if
    N >= 3), the rest train."""
    by_category, ood_ids, episode_objects = _prepare(objects, episode_object_ids, ood)
    pool = _episodes_of(episode_objects, [o for ids in by_category.values() for o in ids])
    n = pool.size
    n_val = round(RATIO[1] * n)
    n_test = round(RATIO[2] * n)
    if n >= 3:
        n_val, n_test = max(n_val, 1), max(n_test, 1)
    shuffled = _rng("in_distribution", seed).permutation(pool)
    test_e, val_e, train_e = (
        shuffled[:n_test],
        shuffled[n_test : n_test + n_val],
        shuffled[n_test + n_val :],
    )
    extra_test = _episodes_of(episode_objects, ood_ids) if ood == "test" else np.zeros(0, np.int64)
    test_e = np.concatenate([test_e, extra_test])

    def objects_of(episodes):
        return tuple(sorted({episode_objects[i] for i in episodes}))

    return Split(
        protocol="in_distribution",
        seed=int(seed),
        train=np.sort(train_e).astype(np.int64),
        val=np.sort(val_e).astype(np.int64),
        test=np.sort(test_e).astype(np.int64),
        train_objects=objects_of(train_e),
        val_objects=objects_of(val_e),
        test_objects=objects_of(test_e),
        ood_objects=tuple(ood_ids),
    )


def deal_folds(by_category: dict[str, list[str]], seed: int, folds: int) -> list[list[str]]:
    """Per fold, its objects in dealing order: each category's ids (sorted, then shuffled by the
    seed) dealt round-robin, categories in sorted order, the dealing going on where the previous
    category stopped (so the folds' sizes, too, differ by at most one)."""
    rng = _rng(OBJECT_CV, seed)
    dealt: list[list[str]] = [[] for _ in range(folds)]
    position = 0
    for category in sorted(by_category):
        ids = sorted(by_category[category])
        for i in rng.permutation(len(ids)):
            dealt[position % folds].append(ids[i])
            position += 1
    return dealt


def _check_cv_sizes(by_category: dict[str, list[str]], folds: int) -> None:
    """Every fold must test something and leave each category one validation and one training
    object; the largest share of a category in one fold is ceil(n / folds)."""
    total = sum(len(ids) for ids in by_category.values())
    if total < folds:
        raise ValueError(
            f"folds={folds}: the object-level cross-validation needs at least one non-OOD object "
            f"per fold, and the objects table has {total}"
        )
    for category, ids in sorted(by_category.items()):
        n = len(ids)
        left = n - -(-n // folds)
        if left < 2:
            raise ValueError(
                f"category {category!r} has {n} object(s); with folds={folds} a test fold can "
                f"leave {left} of them, and the object-level cross-validation needs at least 2 "
                "(one for validation, one for training): use fewer folds"
            )


def object_cv_split(
    objects,
    episode_object_ids,
    seed: int,
    ood: str = "exclude",
    *,
    fold: int = 0,
    folds: int = DEFAULT_FOLDS,
) -> Split:
    """Fold `fold` of the object-level K-fold cross-validation of split seed `seed` (module
    docstring): its test objects, one validation object per category, the rest train."""
    _check_fold(fold, folds)
    by_category, ood_ids, episode_objects = _prepare(objects, episode_object_ids, ood)
    _check_cv_sizes(by_category, folds)
    dealt = deal_folds(by_category, seed, folds)
    test = dealt[fold]
    val = []
    for category in sorted(by_category):
        members = set(by_category[category])
        for step in range(1, folds):
            theirs = [o for o in dealt[(fold + step) % folds] if o in members]
            if theirs:
                val.append(theirs[0])
                break
    held = set(test) | set(val)
    train = [o for ids in by_category.values() for o in ids if o not in held]
    return _finish(
        OBJECT_CV,
        seed,
        train,
        val,
        test,
        ood_ids,
        episode_objects,
        ood if fold == 0 else "exclude",
        fold=fold,
        folds=folds,
    )


def _transfer_pool(objects, episode_object_ids, episode_embodiment, clean):
    ids = [r["object_id"] for r in objects]
    unknown = sorted(set(episode_object_ids) - set(ids))
    if unknown:
        raise ValueError(f"episodes refer to objects not in the objects table: {unknown[:5]}")
    n = len(episode_object_ids)
    if len(episode_embodiment) != n or len(clean) != n:
        raise ValueError(
            f"{n} episode object ids, {len(episode_embodiment)} embodiments, {len(clean)} clean "
            "flags: one of each per episode"
        )
    bad = sorted(set(episode_embodiment) - set(TRANSFER_SOURCE_OF))
    if bad:
        raise ValueError(f"embodiments {bad}: expected {sorted(TRANSFER_SOURCE_OF)}")
    ood_ids = {r["object_id"] for r in objects if r.get("ood_pair")}
    source = np.array([TRANSFER_SOURCE_OF[e] for e in episode_embodiment], dtype=object)
    objects_N = np.asarray(list(episode_object_ids), dtype=object)
    is_ood = np.array([o in ood_ids for o in objects_N], dtype=bool)
    return source, objects_N, is_ood, np.asarray(clean, dtype=bool), sorted(ood_ids)


def transfer_split(
    objects, episode_object_ids, episode_embodiment, clean, seed: int, sources=("tele",)
) -> Split:
    """The transfer protocol's split (see the module docstring) for a row trained on `sources`.

    Args:
      objects: rows of objects.csv. episode_object_ids, episode_embodiment, clean: `(N,)` per
        episode (its object, its `embodiment` attribute, and whether it is a clean success or
        not flagged at all).
      sources: the row's training data, a subset of ("tele", "aug", "h") holding "tele". The
        ID test and validation episodes are the same for every `sources` of a seed.
    """
    sources = tuple(sources)
    if "tele" not in sources or set(sources) - set(TRANSFER_SOURCE_OF.values()):
        raise ValueError(f"sources={sources}: a subset of ('tele', 'aug', 'h') holding 'tele'")
    source, objects_N, is_ood, clean_N, ood_ids = _transfer_pool(
        objects, episode_object_ids, episode_embodiment, clean
    )
    rng = _rng(TRANSFER, seed)
    tele = (source == "tele") & ~is_ood & clean_N
    train, val, test = [], [], []
    for obj in sorted(set(objects_N[tele])):
        episodes = np.flatnonzero(tele & (objects_N == obj))
        shuffled = episodes[rng.permutation(episodes.size)]
        # An object with a single clean episode trains only; otherwise at least one is tested.
        n_test = max(round(0.2 * shuffled.size), 1) if shuffled.size >= 2 else 0
        n_val = 1 if shuffled.size - n_test >= 2 else 0
        test += list(shuffled[:n_test])
        val += list(shuffled[n_test : n_test + n_val])
        train += list(shuffled[n_test + n_val :])
    tele_objects = set(objects_N[tele])
    for extra in ("aug", "h"):
        if extra in sources:
            pick = (source == extra) & clean_N & np.array([o in tele_objects for o in objects_N])
            train += list(np.flatnonzero(pick))

    def objects_of(episodes):
        return tuple(sorted({objects_N[i] for i in episodes}))

    return Split(
        protocol=TRANSFER,
        seed=int(seed),
        train=np.sort(np.asarray(train, dtype=np.int64)),
        val=np.sort(np.asarray(val, dtype=np.int64)),
        test=np.sort(np.asarray(test, dtype=np.int64)),
        train_objects=objects_of(train),
        val_objects=objects_of(val),
        test_objects=objects_of(test),
        ood_objects=tuple(ood_ids),
    )


def transfer_ood_test(objects, episode_object_ids, episode_embodiment, clean) -> np.ndarray:
    """Episode indices `(M,)` of the transfer protocol's OOD test set: every clean
    teleoperation episode of an object with an `ood_pair` tag."""
    source, _, is_ood, clean_N, _ = _transfer_pool(
        objects, episode_object_ids, episode_embodiment, clean
    )
    return np.flatnonzero((source == "tele") & is_ood & clean_N).astype(np.int64)


def make_split(
    protocol: str,
    objects,
    episode_object_ids,
    seed: int,
    ood: str = "exclude",
    *,
    fold: int | None = None,
    folds: int | None = None,
) -> Split:
    """Dispatch on `protocol` (one of SPLIT_PROTOCOLS).

    Args:
      objects: rows of objects.csv (`read_objects_table`); uses object_id, category, ood_pair.
      episode_object_ids: `(N,)` object id of every episode, in the device dataset's order.
      seed: split seed. ood: "exclude" or "test" for objects with an ood_pair tag.
      fold, folds: object_cv only: which fold (default 0) of how many (default DEFAULT_FOLDS).
    """
    functions = {
        "in_distribution": in_distribution_split,
        "held_out_object": held_out_object_split,
        "one_shot": one_shot_split,
    }
    if protocol == OBJECT_CV:
        return object_cv_split(
            objects,
            episode_object_ids,
            seed,
            ood,
            fold=0 if fold is None else fold,
            folds=DEFAULT_FOLDS if folds is None else folds,
        )
    if protocol == TRANSFER:
        raise ValueError(
            f"protocol={protocol!r} needs the episodes' embodiments and outcomes: "
            "use transfer_split"
        )
    if protocol not in functions:
        raise ValueError(f"protocol={protocol!r}, expected one of {SPLIT_PROTOCOLS}")
    if fold is not None or folds is not None:
        raise ValueError(
            f"fold={fold!r}, folds={folds!r}: only the {OBJECT_CV} protocol has folds, "
            f"not {protocol!r}"
        )
    return functions[protocol](objects, episode_object_ids, seed, ood)
