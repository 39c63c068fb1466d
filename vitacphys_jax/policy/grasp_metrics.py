"""The statistics of the paper's grasping evaluation (Fig. 6, Table VI, Fig. 7), host-side NumPy.

Inputs are per-trial arrays `(N,)`: outcome codes (`sim.outcomes.OUTCOMES`: 0 clean, 1
over-force, 2 failure), object ids (any hashable values NumPy can compare: ints or strings), and
grasp forces (g-bar, normalised or in newtons).

- `wilson_interval`: Wilson score intervals for binomial rates, vectorised.
- `outcome_rates`: clean, over-force, total (= clean + over-force, "lift-and-hold") and failure
  rates with Wilson 95 % intervals, per group (method, split, seed, ...).
- `paper_protocol_resample`: the spread of the rates had only 3 trials per object been run, as
  in the paper (bootstrap without replacement within each object).
- `force_agreement`: Table VI, force error, Pearson r, pairwise ordering and the evaluated-object
  ratio of two methods on the objects where both have at least one clean success.
- `force_trend`: Fig. 7, mean force per ground-truth property bin (L/M/H), NaN where empty.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from typing import Any

import numpy as np
import scipy.stats

from vitacphys_jax.sim.outcomes import CLEAN, FAILURE, OVER_FORCE

Z95 = 1.959964  # two-sided 95 %: the standard normal's 0.975 quantile


def wilson_interval(successes, n, z: float = Z95) -> tuple[np.ndarray, np.ndarray]:
    """Wilson score interval (low, high) for k successes out of n, elementwise over broadcast
    arrays (float64; 0-d arrays for scalar inputs). Low is exactly 0 at k = 0 and high exactly 1
    at k = n (as scipy's `binomtest(k, n).proportion_ci(method="wilson")`); NaN where n = 0.

        centre = (k + z^2 / 2) / (n + z^2),
        half   = z sqrt(k (n - k) / n + z^2 / 4) / (n + z^2)
    """
    k = np.asarray(successes, np.float64)
    n = np.asarray(n, np.float64)
    if np.any(k < 0) or np.any(k > n) or np.any(k != np.round(k)) or np.any(n != np.round(n)):
        raise ValueError(f"wilson_interval: need integers 0 <= successes <= n, got {k}, {n}")
    z2 = z * z
    with np.errstate(divide="ignore", invalid="ignore"):
        centre = (k + z2 / 2) / (n + z2)
        half = z * np.sqrt(k * (n - k) / n + z2 / 4) / (n + z2)
    low = np.where(k == 0, 0.0, centre - half)
    high = np.where(k == n, 1.0, centre + half)
    empty = n == 0
    return np.where(empty, np.nan, low), np.where(empty, np.nan, high)


@dataclasses.dataclass(frozen=True)
class Rate:
    """k of n trials: rate = k / n (NaN when n = 0) with its Wilson interval [low, high]."""

    k: int
    n: int
    rate: float
    low: float
    high: float


def _rate(k: int, n: int, z: float) -> Rate:
    low, high = wilson_interval(k, n, z)
    return Rate(int(k), int(n), k / n if n else float("nan"), float(low), float(high))


@dataclasses.dataclass(frozen=True)
class OutcomeRates:
    """Rates of one group of n trials; total = clean + over-force (the paper's lift-and-hold)."""

    n: int
    clean: Rate
    over_force: Rate
    total: Rate
    failure: Rate


def _check_codes(outcome_codes) -> np.ndarray:
    codes = np.asarray(outcome_codes)
    if codes.ndim != 1:
        raise ValueError(f"outcome_codes must be 1-D, got shape {codes.shape}")
    valid = (CLEAN, OVER_FORCE, FAILURE)
    if codes.size and not np.all(np.isin(codes, valid)):
        raise ValueError(f"outcome_codes must be in {valid}, got {np.unique(codes)}")
    return codes.astype(np.int64)


def _check_same_length(name: str, values, n: int) -> np.ndarray:
    values = np.asarray(values)
    if values.shape != (n,):
        raise ValueError(f"{name} has shape {values.shape}, expected ({n},)")
    return values


def outcome_rates(outcome_codes, groups=None, *, z: float = Z95) -> dict[Any, OutcomeRates]:
    """Outcome rates per group, with Wilson intervals (95 % for the default z).

    Args:
      outcome_codes: `(N,)` ints in {0 clean, 1 over-force, 2 failure}.
      groups: `(N,)` group labels (e.g. method names or "ID"/"OOD"), or None for one group.
    Returns:
      {group: OutcomeRates}, groups in sorted order (Python scalars as keys); the single key is
      "all" when `groups` is None.
    """
    codes = _check_codes(outcome_codes)
    if groups is None:
        labels, members = ["all"], [np.ones(codes.shape, bool)]
    else:
        groups = _check_same_length("groups", groups, codes.shape[0])
        uniques = np.unique(groups)
        labels = [u.item() for u in uniques]
        members = [groups == u for u in uniques]
    out = {}
    for label, member in zip(labels, members):
        c = codes[member]
        n = int(c.size)
        n_clean, n_over = int(np.sum(c == CLEAN)), int(np.sum(c == OVER_FORCE))
        out[label] = OutcomeRates(
            n=n,
            clean=_rate(n_clean, n, z),
            over_force=_rate(n_over, n, z),
            total=_rate(n_clean + n_over, n, z),
            failure=_rate(n - n_clean - n_over, n, z),
        )
    return out


@dataclasses.dataclass(frozen=True)
class Spread:
    """Mean and 2.5 / 97.5 percentiles of a resampled rate; `draws_D` holds every draw."""

    mean: float
    low: float
    high: float
    draws_D: np.ndarray


def paper_protocol_resample(
    outcome_codes,
    object_ids,
    per_object: int = 3,
    draws: int = 1000,
    *,
    rng: np.random.Generator,
) -> dict[str, Spread]:
    """How much the rates move when only `per_object` trials per object are run (the paper: 3).

    Each draw picks `per_object` of every object's trials at random without replacement and
    computes the rates over all picked trials (objects equally weighted, as in the paper).

    Args:
      outcome_codes: `(N,)` outcome codes; object_ids: `(N,)` object of each trial (every object
        needs at least `per_object` trials); rng: the only source of randomness.
    Returns:
      {"clean": Spread, "over_force": Spread, "total": Spread}, each over `draws` draws.
    """
    codes = _check_codes(outcome_codes)
    ids = _check_same_length("object_ids", object_ids, codes.shape[0])
    if per_object < 1 or draws < 1:
        raise ValueError(f"per_object={per_object} and draws={draws} must be >= 1")
    objects = np.unique(ids)
    if objects.size == 0:
        raise ValueError("paper_protocol_resample: no trials")
    counts = {name: np.zeros(draws, np.int64) for name in ("clean", "over_force")}
    for obj in objects:
        obj_codes = codes[ids == obj]
        if obj_codes.size < per_object:
            raise ValueError(
                f"object {obj.item()!r} has {obj_codes.size} trials, fewer than per_object="
                f"{per_object}"
            )
        # a uniformly random subset per draw: the first per_object of a random permutation
        pick_DP = np.argsort(rng.random((draws, obj_codes.size)), axis=1)[:, :per_object]
        picked_DP = obj_codes[pick_DP]
        counts["clean"] += np.sum(picked_DP == CLEAN, axis=1)
        counts["over_force"] += np.sum(picked_DP == OVER_FORCE, axis=1)
    n = per_object * objects.size
    rates = {
        "clean": counts["clean"] / n,
        "over_force": counts["over_force"] / n,
        "total": (counts["clean"] + counts["over_force"]) / n,
    }
    return {
        name: Spread(
            float(np.mean(r)), float(np.percentile(r, 2.5)), float(np.percentile(r, 97.5)), r
        )
        for name, r in rates.items()
    }


@dataclasses.dataclass(frozen=True)
class ForceAgreement:
    """One method's Table VI row (see `force_agreement`).

    abs_err: mean over retained objects of |per-object mean force - reference|.
    abs_err_trials: mean over the retained objects' clean trials of |force - reference| (the
      paper's E_force formula, tex:544-546, which sums over trials).
    pearson_r: Pearson r of per-object means against references (NaN for < 3 objects or a
      constant side). pairwise: ordering accuracy over `n_pairs` object pairs (NaN if none).
    n_retained / n_evaluated = retained_ratio. objects, means, references: the retained objects
      (sorted) and their per-object mean forces and references, float64 `(n_retained,)`.
    abs_err_by_object: `(n_retained,)` per retained object, the mean over its clean trials of
      |force - reference| (two methods' rows pair object by object).
    """

    abs_err: float
    abs_err_trials: float
    pearson_r: float
    pairwise: float
    n_pairs: int
    n_retained: int
    n_evaluated: int
    retained_ratio: float
    objects: tuple
    means: np.ndarray
    references: np.ndarray
    abs_err_by_object: np.ndarray


def _pearson(x: np.ndarray, y: np.ndarray) -> float:
    if x.size < 3 or np.ptp(x) == 0 or np.ptp(y) == 0:
        return float("nan")
    return float(scipy.stats.pearsonr(x, y).statistic)


def pairwise_ordering(means, references, *, method_ties: str = "wrong") -> tuple[float, int]:
    """(accuracy, pairs counted) of the ordering of `means` `(M,)` against `references` `(M,)`.

    Pairs i < j whose references differ are counted; a pair is right when its means differ in
    the same direction. A pair whose means tie is wrong with `method_ties="wrong"` (a method that
    gives every object the same force scores 0, not undefined), or left out with "exclude" (the
    paper's text: "pairs with ties in either the teleop or the robot value are excluded").
    Accuracy is NaN when no pair is counted.
    """
    if method_ties not in ("wrong", "exclude"):
        raise ValueError(f"method_ties={method_ties!r} not in ('wrong', 'exclude')")
    m = np.asarray(means, np.float64)
    r = np.asarray(references, np.float64)
    i, j = np.triu_indices(m.size, k=1)
    dm, dr = m[i] - m[j], r[i] - r[j]
    counted = dr != 0
    if method_ties == "exclude":
        counted &= dm != 0
    right = counted & (np.sign(dm) == np.sign(dr))
    n_pairs = int(np.sum(counted))
    return (float(np.sum(right)) / n_pairs if n_pairs else float("nan")), n_pairs


def _per_object_clean_means(force, clean, ids, objects):
    """{object: (mean force of its clean trials, forces)} for objects with a clean trial."""
    out = {}
    for obj in objects:
        sel = clean & (ids == obj)
        if np.any(sel):
            f = force[sel]
            if not np.all(np.isfinite(f)):
                raise ValueError(f"non-finite force on a clean trial of object {obj!r}")
            out[obj] = f
    return out


def force_agreement(
    force_A,
    clean_A,
    force_B,
    clean_B,
    object_ids,
    reference_by_object: Mapping,
    *,
    object_ids_B=None,
    method_ties: str = "wrong",
) -> tuple[ForceAgreement, ForceAgreement]:
    """Table VI for methods A and B, on the objects where BOTH have at least one clean success.

    Per retained object, each method's force is the mean over its clean trials of that object;
    the reference is the teleoperation mean `reference_by_object[obj]`.

    Args:
      force_A, clean_A: `(N,)` grasp force and clean-success flag of A's trials (forces of
        non-clean trials are ignored and may be NaN); likewise force_B, clean_B.
      object_ids: `(N,)` object of each trial of A, and of B unless `object_ids_B` `(N_B,)` is
        given (methods run on different trial sets).
      reference_by_object: object id -> reference force; needed for every retained object.
      method_ties: how pairs with tied method means count in the pairwise accuracy
        (`pairwise_ordering`); "wrong" by default, "exclude" as the paper's text says.
    Returns:
      (ForceAgreement of A, ForceAgreement of B). The evaluated objects are all objects with a
      trial of either method; both share objects, references and the retained ratio.
    """
    ids_A = np.asarray(object_ids)
    n_A = ids_A.shape[0]
    ids_B = ids_A if object_ids_B is None else np.asarray(object_ids_B)
    n_B = ids_B.shape[0]
    force_A = _check_same_length("force_A", force_A, n_A).astype(np.float64)
    clean_A = _check_same_length("clean_A", clean_A, n_A).astype(bool)
    force_B = _check_same_length("force_B", force_B, n_B).astype(np.float64)
    clean_B = _check_same_length("clean_B", clean_B, n_B).astype(bool)
    evaluated = [u.item() for u in np.unique(np.concatenate([ids_A, ids_B]))]
    per_A = _per_object_clean_means(force_A, clean_A, ids_A, evaluated)
    per_B = _per_object_clean_means(force_B, clean_B, ids_B, evaluated)
    retained = [obj for obj in evaluated if obj in per_A and obj in per_B]
    missing = [obj for obj in retained if obj not in reference_by_object]
    if missing:
        raise ValueError(f"reference_by_object has no reference for objects {missing}")
    refs = np.array([float(reference_by_object[obj]) for obj in retained], np.float64)
    if not np.all(np.isfinite(refs)):
        raise ValueError("reference_by_object has non-finite references for retained objects")

    def row(per):
        means = np.array([np.mean(per[obj]) for obj in retained], np.float64)
        trial_err = [np.abs(per[obj] - ref) for obj, ref in zip(retained, refs)]
        accuracy, n_pairs = pairwise_ordering(means, refs, method_ties=method_ties)
        n_ret, n_eval = len(retained), len(evaluated)
        return ForceAgreement(
            abs_err=float(np.mean(np.abs(means - refs))) if n_ret else float("nan"),
            abs_err_trials=float(np.mean(np.concatenate(trial_err))) if n_ret else float("nan"),
            pearson_r=_pearson(means, refs),
            pairwise=accuracy,
            n_pairs=n_pairs,
            n_retained=n_ret,
            n_evaluated=n_eval,
            retained_ratio=n_ret / n_eval if n_eval else float("nan"),
            objects=tuple(retained),
            means=means,
            references=refs.copy(),
            abs_err_by_object=np.array([np.mean(e) for e in trial_err], np.float64),
        )

    return row(per_A), row(per_B)


def force_trend(force, bin_index, n_bins: int = 3) -> tuple[np.ndarray, np.ndarray]:
    """Mean force per ground-truth property bin (Fig. 7: L/M/H for n_bins = 3).

    Args:
      force: `(N,)` finite forces of the trials to show (e.g. clean successes only).
      bin_index: `(N,)` ints in [0, n_bins), each trial's object's bin.
    Returns:
      (mean_B float64 `(n_bins,)`, NaN for an empty bin, the paper's "X"; count_B int64).
    """
    force = np.asarray(force, np.float64)
    if force.ndim != 1:
        raise ValueError(f"force must be 1-D, got shape {force.shape}")
    bins = _check_same_length("bin_index", bin_index, force.shape[0])
    if n_bins < 1:
        raise ValueError(f"n_bins={n_bins} must be >= 1")
    if bins.size and (not np.all(bins == np.round(bins)) or bins.min() < 0 or bins.max() >= n_bins):
        raise ValueError(f"bin_index must be ints in [0, {n_bins}), got {np.unique(bins)}")
    if not np.all(np.isfinite(force)):
        raise ValueError("force has non-finite values: pass only the trials to average")
    bins = bins.astype(np.int64)
    count_B = np.bincount(bins, minlength=n_bins)
    sum_B = np.bincount(bins, weights=force, minlength=n_bins)
    with np.errstate(invalid="ignore", divide="ignore"):
        mean_B = np.where(count_B > 0, sum_B / np.maximum(count_B, 1), np.nan)
    return mean_B, count_B
