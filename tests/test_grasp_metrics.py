"""Grasping-evaluation statistics (`policy/grasp_metrics.py`) against scipy, brute-force loops
and hand-worked examples."""

import itertools

import numpy as np
import pytest
import scipy.stats

from vitacphys_jax.policy import grasp_metrics as gm
from vitacphys_jax.sim import outcomes


def test_wilson_matches_scipy():
    ks, ns = [], []
    for n in (1, 2, 3, 5, 12, 36, 40, 120, 800):
        for k in sorted({0, 1, n // 3, n // 2, n - 1, n}):
            if 0 <= k <= n:
                ks.append(k)
                ns.append(n)
    low, high = gm.wilson_interval(np.array(ks), np.array(ns))
    for k, n, lo, hi in zip(ks, ns, low, high):
        ci = scipy.stats.binomtest(k, n).proportion_ci(method="wilson")
        np.testing.assert_allclose([lo, hi], [ci.low, ci.high], rtol=0, atol=1e-7)
    assert low[np.array(ks) == 0].max() == 0.0
    assert high[np.array(ks) == np.array(ns)].min() == 1.0


def test_wilson_broadcast_scalar_and_empty():
    lo, hi = gm.wilson_interval(114, 120)
    assert lo.shape == () and 0.89 < float(lo) < 0.95 < float(hi) < 0.99
    lo, hi = gm.wilson_interval(np.array([[0], [3]]), np.array([3, 6]))
    assert lo.shape == (2, 2)
    lo, hi = gm.wilson_interval(0, 0)
    assert np.isnan(lo) and np.isnan(hi)
    with pytest.raises(ValueError):
        gm.wilson_interval(4, 3)


def test_outcome_rates_per_group():
    C, O, F = outcomes.CLEAN, outcomes.OVER_FORCE, outcomes.FAILURE
    assert outcomes.OUTCOMES == ("clean", "over_force", "failure")
    codes = np.array([C, C, O, F, C, O, O, F])
    groups = np.array(["ours", "ours", "ours", "ours", "act", "act", "act", "act"])
    rates = gm.outcome_rates(codes, groups)
    assert list(rates) == ["act", "ours"]
    ours = rates["ours"]
    assert ours.n == 4 and ours.clean.k == 2 and ours.over_force.k == 1 and ours.total.k == 3
    assert ours.clean.rate == 0.5 and ours.total.rate == 0.75 and ours.failure.rate == 0.25
    lo, hi = gm.wilson_interval(3, 4)
    assert (ours.total.low, ours.total.high) == (float(lo), float(hi))
    act = rates["act"]
    assert (act.clean.k, act.over_force.k, act.total.k, act.n) == (1, 2, 3, 4)
    everything = gm.outcome_rates(codes)["all"]
    assert everything.n == 8 and everything.total.k == 6 and everything.clean.rate == 3 / 8
    with pytest.raises(ValueError):
        gm.outcome_rates(np.array([0, 3]))


def test_paper_protocol_resample():
    rng = np.random.default_rng(0)
    n_obj, per = 6, 20
    ids = np.repeat(np.arange(n_obj), per)
    codes = rng.choice(3, size=ids.size, p=[0.6, 0.2, 0.2])
    out = gm.paper_protocol_resample(codes, ids, per_object=3, draws=400, rng=rng)
    clean, total = out["clean"], out["total"]
    assert clean.draws_D.shape == (400,)
    # every draw is a rate over 3 x 6 = 18 trials
    np.testing.assert_allclose(clean.draws_D * 18, np.round(clean.draws_D * 18), atol=1e-9)
    assert clean.low <= clean.mean <= clean.high and total.low <= total.mean <= total.high
    # without replacement within object: the mean is near the full-data rate
    assert abs(clean.mean - np.mean(codes == 0)) < 0.03
    assert abs(total.mean - np.mean(codes <= 1)) < 0.03
    np.testing.assert_allclose(total.draws_D, clean.draws_D + out["over_force"].draws_D)
    # exactly 3 trials per object: every draw takes them all
    ids3 = np.repeat(np.arange(4), 3)
    codes3 = np.array([0, 0, 1, 2, 2, 2, 0, 1, 1, 0, 0, 0])
    exact = gm.paper_protocol_resample(codes3, ids3, draws=50, rng=rng)
    assert exact["clean"].low == exact["clean"].high == 6 / 12
    assert exact["total"].mean == 9 / 12
    with pytest.raises(ValueError, match="fewer"):
        gm.paper_protocol_resample(codes3, ids3, per_object=4, rng=rng)


def _brute_force_agreement(fa, ca, fb, cb, ids, ref):
    objs = sorted(set(ids.tolist()))
    keep = [
        o
        for o in objs
        if any(ca[i] and ids[i] == o for i in range(len(ids)))
        and any(cb[i] and ids[i] == o for i in range(len(ids)))
    ]
    rows = []
    for f, c in ((fa, ca), (fb, cb)):
        means, errs = [], []
        for o in keep:
            vals = [f[i] for i in range(len(ids)) if c[i] and ids[i] == o]
            means.append(sum(vals) / len(vals))
            errs += [abs(v - ref[o]) for v in vals]
        refs = [ref[o] for o in keep]
        mae = sum(abs(m - r) for m, r in zip(means, refs)) / len(keep)
        right = total = 0
        for a, b in itertools.combinations(range(len(keep)), 2):
            if refs[a] == refs[b]:
                continue
            total += 1
            right += (means[a] - means[b]) * (refs[a] - refs[b]) > 0
        r = scipy.stats.pearsonr(means, refs).statistic
        rows.append((mae, sum(errs) / len(errs), r, right / total, len(keep) / len(objs)))
    return rows


def test_force_agreement_against_brute_force():
    rng = np.random.default_rng(3)
    n_obj, per = 10, 5
    ids = np.repeat(np.arange(n_obj), per)
    fa = rng.uniform(0.1, 1.0, ids.size)
    fb = rng.uniform(0.1, 1.0, ids.size)
    ca = rng.random(ids.size) < 0.5
    cb = rng.random(ids.size) < 0.4
    cb[ids == 2] = False  # object 2 dropped: B never cleanly grasps it
    fa[~ca] = np.nan  # forces of non-clean trials are ignored
    ref = {o: float(rng.uniform(0.1, 1.0)) for o in range(n_obj)}
    ref[7] = ref[5]  # a tied reference pair is left out
    a, b = gm.force_agreement(fa, ca, fb, cb, ids, ref)
    want = _brute_force_agreement(fa, ca, fb, cb, ids, ref)
    for got, (mae, mae_trials, r, pair, ratio) in zip((a, b), want):
        np.testing.assert_allclose(
            [got.abs_err, got.abs_err_trials, got.pearson_r, got.pairwise, got.retained_ratio],
            [mae, mae_trials, r, pair, ratio],
            rtol=1e-12,
        )
    assert 2 not in a.objects and a.objects == b.objects and a.n_evaluated == n_obj


def test_force_agreement_hand_worked():
    # objects 0..3; A cleanly grasps all, B all but 3: objects 0, 1, 2 retained (3 of 4)
    ids = np.array([0, 0, 1, 1, 2, 3])
    fa = np.array([0.2, 0.4, 0.5, 0.5, 0.5, 0.9])
    ca = np.ones(6, bool)
    fb = np.array([0.1, 0.1, 0.6, 0.6, 0.8, 0.9])
    cb = np.array([1, 0, 1, 1, 1, 0], bool)
    ref = {0: 0.3, 1: 0.6, 2: 0.7, 3: 1.0}
    a, b = gm.force_agreement(fa, ca, fb, cb, ids, ref)
    assert a.objects == (0, 1, 2) and a.retained_ratio == 0.75 and a.n_retained == 3
    # A's means 0.3, 0.5, 0.5: errors 0, 0.1, 0.2
    np.testing.assert_allclose(a.means, [0.3, 0.5, 0.5])
    np.testing.assert_allclose(a.abs_err, 0.1)
    np.testing.assert_allclose(a.abs_err_trials, (0.1 + 0.1 + 0.1 + 0.1 + 0.2) / 5)
    # per object, the mean trial error: object 0 (|0.2-0.3| + |0.4-0.3|) / 2, 1: 0.1, 2: 0.2
    np.testing.assert_allclose(a.abs_err_by_object, [0.1, 0.1, 0.2])
    # pairs (0,1) right, (0,2) right, (1,2) tied means: wrong by default, left out on request
    assert a.pairwise == pytest.approx(2 / 3) and a.n_pairs == 3
    a_ex, _ = gm.force_agreement(fa, ca, fb, cb, ids, ref, method_ties="exclude")
    assert a_ex.pairwise == 1.0 and a_ex.n_pairs == 2
    # B's means 0.1 (only its clean trial), 0.6, 0.8: all pairs right
    np.testing.assert_allclose(b.means, [0.1, 0.6, 0.8])
    np.testing.assert_allclose(b.abs_err, (0.2 + 0.0 + 0.1) / 3)
    assert b.pairwise == 1.0
    np.testing.assert_allclose(
        b.pearson_r, scipy.stats.pearsonr([0.1, 0.6, 0.8], [0.3, 0.6, 0.7])[0]
    )
    # fewer than 3 objects, or a constant side: Pearson r is NaN
    two, _ = gm.force_agreement(fa[:4], ca[:4], fb[:4], cb[:4], ids[:4], ref)
    assert np.isnan(two.pearson_r) and two.pairwise == 1.0
    const = np.full(6, 0.5)
    flat, _ = gm.force_agreement(const, ca, fb, cb, ids, ref)
    assert np.isnan(flat.pearson_r) and flat.pairwise == 0.0
    with pytest.raises(ValueError, match="reference"):
        gm.force_agreement(fa, ca, fb, cb, ids, {0: 0.3, 1: 0.6})


def test_force_agreement_separate_trial_sets():
    ids_a, ids_b = np.array(["cup", "cup", "egg"]), np.array(["egg", "box"])
    a, b = gm.force_agreement(
        np.array([0.2, 0.4, 0.5]),
        np.ones(3, bool),
        np.array([0.6, 0.1]),
        np.ones(2, bool),
        ids_a,
        {"egg": 0.55},
        object_ids_B=ids_b,
    )
    assert a.objects == ("egg",) and a.n_evaluated == 3 and b.retained_ratio == 1 / 3
    np.testing.assert_allclose([a.abs_err, b.abs_err], [0.05, 0.05])
    assert np.isnan(a.pairwise) and a.n_pairs == 0


def test_force_trend():
    force = np.array([1.0, 3.0, 2.0, 6.0])
    bins = np.array([0, 0, 2, 2])
    mean, count = gm.force_trend(force, bins)
    np.testing.assert_array_equal(count, [2, 0, 2])
    np.testing.assert_array_equal(mean[[0, 2]], [2.0, 4.0])
    assert np.isnan(mean[1])
    mean, count = gm.force_trend(np.zeros(0), np.zeros(0, int), n_bins=3)
    assert np.all(np.isnan(mean)) and np.all(count == 0)
    with pytest.raises(ValueError):
        gm.force_trend(force, np.array([0, 1, 2, 3]))
    with pytest.raises(ValueError):
        gm.force_trend(np.array([1.0, np.nan]), np.array([0, 1]))
