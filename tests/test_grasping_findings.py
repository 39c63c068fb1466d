"""The grasping findings that compare two differences or two force errors carry an interval,
checked against scipy and hand-worked numbers, and old records are reported by the same rule."""

import math

import numpy as np
import pytest
import scipy.stats

from experiments import grasping_report as gr

CLAIM_GAP = "Ours' advantage over ACT in clean success is larger on OOD than ID"


def _diff(mean, half):
    return {"mean": mean, "low": mean - half, "high": mean + half, "n_objects": 10}


def test_gap_finding_adds_the_splits_variances():
    # ID: -0.03 +- 0.05, OOD: +0.02 +- 0.12 (half-widths of normal 95 % intervals)
    f = gr.gap_finding(_diff(-0.03, 0.05), _diff(0.02, 0.12))
    assert f["claim"] == CLAIM_GAP
    half = math.hypot(0.05, 0.12)  # = 0.13: independent object sets
    assert f["numbers"]["ood_minus_id"] == pytest.approx(0.05)
    assert f["numbers"]["low"] == pytest.approx(0.05 - half)
    assert f["numbers"]["high"] == pytest.approx(0.05 + half)
    assert f["verdict"] == "unclear"
    assert gr.gap_finding(_diff(0.0, 0.03), _diff(0.3, 0.04))["verdict"] == "holds"
    assert gr.gap_finding(_diff(0.3, 0.03), _diff(0.0, 0.04))["verdict"] == "refuted"


def _table6(ours, act, objects=("a", "b", "c", "d")):
    row = {"comparison": "ACT vs. Ours", "split": "OOD", "retained": f"{len(objects)}/6"}
    return [
        {
            **row,
            "method": "phys",
            "abs_err": float(np.mean(ours)),
            "objects": list(objects),
            "abs_err_by_object": list(ours),
        },
        {
            **row,
            "method": "act",
            "abs_err": float(np.mean(act)),
            "objects": list(objects),
            "abs_err_by_object": list(act),
        },
    ]


def test_force_finding_is_a_paired_t_interval():
    ours = [0.10, 0.05, 0.20, 0.08]
    act = [0.12, 0.09, 0.18, 0.15]
    (f,) = gr.force_findings(_table6(ours, act))
    want = scipy.stats.ttest_rel(ours, act).confidence_interval(0.95)
    assert f["numbers"]["ours_minus_act"] == pytest.approx(np.mean(np.subtract(ours, act)))
    assert f["numbers"]["low"] == pytest.approx(want.low)
    assert f["numbers"]["high"] == pytest.approx(want.high)
    assert f["verdict"] == "unclear"  # a point estimate in favour is not enough
    # ours smaller on every object by a steady margin: the interval excludes zero
    (f,) = gr.force_findings(_table6([0.05, 0.06, 0.07, 0.08], [0.10, 0.12, 0.12, 0.14]))
    assert f["verdict"] == "holds"
    (f,) = gr.force_findings(_table6([0.10, 0.12, 0.12, 0.14], [0.05, 0.06, 0.07, 0.08]))
    assert f["verdict"] == "refuted"
    with pytest.raises(ValueError, match="other objects"):
        t = _table6(ours, act)
        t[1]["objects"] = ["a", "b", "c", "e"]
        gr.force_findings(t)


def test_revise_findings_reports_an_old_record_by_the_current_rule():
    old_force = "On OOD objects both grasp cleanly, ours' force is closer to teleoperation than "
    findings = [
        {
            "claim": "Ours (GT properties) grasps cleanly more often than ACT on ID",
            "numbers": _diff(-0.03, 0.05),
            "verdict": "unclear",
        },
        {
            "claim": "Ours (GT properties) grasps cleanly more often than ACT on OOD",
            "numbers": _diff(0.02, 0.12),
            "verdict": "unclear",
        },
        {"claim": CLAIM_GAP, "numbers": {"ood_minus_id": 0.05}, "verdict": "holds"},
        {"claim": old_force + "ACT's (Table VI abs. err.)", "numbers": {}, "verdict": "holds"},
        {"claim": "something else", "numbers": {}, "verdict": "holds"},
    ]
    table6 = _table6([0.1, 0.2], [0.2, 0.3])
    for row in table6:  # a record from before the per-object errors were kept
        del row["abs_err_by_object"], row["objects"]
    revised = gr.revise_findings({"findings": findings, "table6": table6})
    verdicts = [f["verdict"] for f in revised["findings"]]
    untested = "untested (this record keeps no per-object errors)"
    assert verdicts == ["unclear", "unclear", "unclear", untested, "holds"]
    assert findings[2]["verdict"] == "holds"  # the input is not changed
    # a current record comes back as it is
    current = {"findings": revised["findings"], "table6": _table6([0.1, 0.2], [0.2, 0.3])}
    again = gr.revise_findings(gr.revise_findings(current))
    assert again["findings"][:3] == revised["findings"][:3]
