"""The paper's qualitative findings, checked against our numbers (never written by hand).

Each finding compares two rows that differ in one thing (e.g. ordinal vs cross-entropy heads on
held-out objects) on the paper's main metrics. For our runs, two rows are comparable when
everything else they were trained with is the same (their config payloads agree outside the
fields the finding varies). The verdict is computed from the means: "agrees" when every compared
metric moves in the paper's direction, "does not agree" otherwise; a difference smaller than the
larger of the two rows' seed std is flagged as within seed spread.

Rows of our object-level cross-validation (protocol "object_cv", experiments.cross_validation)
stand for the held-out-object protocol in the findings, and are paired only with each other.
When both rows of such a pair have per-object scores (experiments.paired), each metric also gets
the paired per-object difference with its confidence interval; it is "resolved" when the
interval excludes 0, which replaces the seed-spread flag for these rows.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence

from data_pipeline.splits import OBJECT_CV
from experiments.paired import paired_comparison
from experiments.paper_reference import TABLE_II, TABLE_III, TABLE_IV, TABLE_V, PaperRow
from experiments.tables import HIGHER_IS_BETTER

# Fields a finding may vary; all others must agree for two rows to be compared.
VARIED_FIELDS = (
    "model.ablation",
    "model.head",
    "train.task_weighting",
    "train.manual_weights",
    "protocol",
)


@dataclasses.dataclass(frozen=True)
class Finding:
    """`better` should beat `worse` on each metric (in the metric's own direction)."""

    key: str
    statement: str
    better: dict  # row selector: protocol, ablation, head, weighting
    worse: dict
    metrics: tuple[str, ...]
    paper_better: PaperRow
    paper_worse: PaperRow


def _sel(protocol="held_out_object", ablation="none", head="ordinal", weighting="gradnorm"):
    return {"protocol": protocol, "ablation": ablation, "head": head, "weighting": weighting}


def _transfer(split: str, init: str, *sources: str) -> dict:
    """A Table V row: its test split ("id", "ood"), initialisation and training sources."""
    return {**_sel("transfer"), "split": split, "init": init, "sources": list(sources)}


def _table5(split: str, init: str, *sources: str) -> PaperRow:
    return TABLE_V[(split, init, tuple(sources))]


MAIN = ("mass_acc", "stiffness_mape", "friction_acc")
FINDINGS = (
    Finding(
        "ordinal_vs_ce",
        "ordinal regression beats cross entropy on mass accuracy",
        _sel(),
        _sel(head="ce"),
        ("mass_acc",),
        TABLE_IV["ours"],
        TABLE_IV["cross_entropy"],
    ),
    Finding(
        "no_flow_hurts_all",
        "removing both flow branches hurts all three tasks",
        _sel(),
        _sel(ablation="no_flow"),
        MAIN,
        TABLE_III["none"],
        TABLE_III["no_flow"],
    ),
    Finding(
        "text_helps_mass_stiffness",
        "the text prior helps mass and stiffness",
        _sel(),
        _sel(ablation="no_text"),
        ("mass_acc", "stiffness_mape"),
        TABLE_III["none"],
        TABLE_III["no_text"],
    ),
    Finding(
        "text_alone_poor",
        "text alone cannot replace interaction (all three tasks worse)",
        _sel(),
        _sel(ablation="text_only"),
        MAIN,
        TABLE_III["none"],
        TABLE_III["text_only"],
    ),
    # "Removing either the visual or tactile content stream reduces mass accuracy [...] and
    # increases stiffness MAPE [...]. Removing the visual content stream causes the largest
    # decrease in friction-coefficient accuracy" (Ablation Studies).
    Finding(
        "visual_content_helps_all",
        "the visual content stream helps all three tasks",
        _sel(),
        _sel(ablation="no_visual_content"),
        MAIN,
        TABLE_III["none"],
        TABLE_III["no_visual_content"],
    ),
    Finding(
        "tactile_content_helps_mass_stiffness",
        "the tactile content stream helps mass and stiffness",
        _sel(),
        _sel(ablation="no_tactile_content"),
        ("mass_acc", "stiffness_mape"),
        TABLE_III["none"],
        TABLE_III["no_tactile_content"],
    ),
    # "Removing tactile flow reduces mass and friction-coefficient accuracy [...] but improves
    # stiffness MAPE": only the two classification tasks are claimed.
    Finding(
        "tactile_flow_helps_mass_friction",
        "the tactile flow branch helps mass and friction",
        _sel(),
        _sel(ablation="no_tactile_flow"),
        ("mass_acc", "friction_acc"),
        TABLE_III["none"],
        TABLE_III["no_tactile_flow"],
    ),
    Finding(
        "gradnorm_vs_manual",
        "GradNorm beats equal manual weights on all three tasks",
        _sel(),
        _sel(weighting="manual"),
        MAIN,
        TABLE_IV["ours"],
        TABLE_IV["manual"],
    ),
    Finding(
        "held_out_harder",
        "held-out objects are harder than in-distribution episodes",
        _sel("in_distribution"),
        _sel(),
        MAIN,
        TABLE_II["in_distribution"],
        TABLE_II["held_out_object"],
    ),
    # Table V (Sec. V-B): "With all three data sources, pretraining followed by fine-tuning
    # improves mass and friction-coefficient accuracy over training from scratch [...] and
    # reduces stiffness MAPE" on OOD objects.
    Finding(
        "pretraining_helps_ood_transfer",
        "fine-tuning the human-pretrained model beats training from scratch on OOD robot objects",
        _transfer("ood", "pretrained", "tele", "aug", "h"),
        _transfer("ood", "scratch", "tele", "aug", "h"),
        MAIN,
        _table5("ood", "pretrained", "tele", "aug", "h"),
        _table5("ood", "scratch", "tele", "aug", "h"),
    ),
    # "augmentation alone is not uniformly beneficial": on OOD objects, adding Aug to Tele raises
    # mass accuracy but lowers friction accuracy and raises stiffness MAPE.
    Finding(
        "augmentation_helps_ood_mass",
        "adding robot-style video to teleoperation raises OOD mass accuracy",
        _transfer("ood", "pretrained", "tele", "aug"),
        _transfer("ood", "pretrained", "tele"),
        ("mass_acc",),
        _table5("ood", "pretrained", "tele", "aug"),
        _table5("ood", "pretrained", "tele"),
    ),
    Finding(
        "augmentation_alone_hurts_ood_friction_stiffness",
        "teleoperation alone beats teleoperation + robot-style video on OOD friction and stiffness",
        _transfer("ood", "pretrained", "tele"),
        _transfer("ood", "pretrained", "tele", "aug"),
        ("stiffness_mape", "friction_acc"),
        _table5("ood", "pretrained", "tele"),
        _table5("ood", "pretrained", "tele", "aug"),
    ),
    Finding(
        "matched_human_data_completes_transfer",
        "adding matched-action human data to Tele+Aug gives the best OOD transfer",
        _transfer("ood", "pretrained", "tele", "aug", "h"),
        _transfer("ood", "pretrained", "tele", "aug"),
        MAIN,
        _table5("ood", "pretrained", "tele", "aug", "h"),
        _table5("ood", "pretrained", "tele", "aug"),
    ),
    Finding(
        "one_shot_hardest",
        "one-shot is harder than held-out objects",
        _sel(),
        _sel("one_shot"),
        MAIN,
        TABLE_II["held_out_object"],
        TABLE_II["one_shot"],
    ),
)


def _beats(a: float, b: float, metric: str) -> bool:
    return a > b if HIGHER_IS_BETTER[metric] else a < b


def compare(better_mean, worse_mean, metrics, better_std=None, worse_std=None) -> dict:
    """Per metric: the two means, whether `better` beats `worse`, and whether within seed spread."""
    out = {}
    for m in metrics:
        a, b = better_mean.get(m), worse_mean.get(m)
        ok = a is not None and b is not None and math.isfinite(a) and math.isfinite(b)
        spread = max((s or {}).get(m) or 0.0 for s in (better_std, worse_std))
        out[m] = {
            "better": a,
            "worse": b,
            "beats": bool(ok and _beats(a, b, m)),
            "within_spread": bool(ok and math.isfinite(spread) and abs(a - b) <= spread),
        }
    return out


def verdict(comparison: dict) -> str:
    return "agrees" if all(c["beats"] for c in comparison.values()) else "does not agree"


def _cv(row: dict) -> bool:
    return row.get("protocol") == OBJECT_CV


def _matches(row: dict, sel: dict) -> bool:
    # a CV row answers the findings of the held-out-object protocol, whose objects it tests
    protocol = "held_out_object" if _cv(row) else row.get("protocol")
    return all((protocol if k == "protocol" else row.get(k)) == v for k, v in sel.items())


def _comparable(a: dict, b: dict) -> bool:
    fa, fb = a["payload_flat"], b["payload_flat"]
    # Table V's rows differ in their data sources and start (the payload's "transfer" entry)
    keys = {k for k in set(fa) | set(fb) if not k.startswith("transfer.")} - set(VARIED_FIELDS)
    return all(fa.get(k) == fb.get(k) for k in keys)


def evaluate_findings(rows: Sequence[dict]) -> list[dict]:
    """For each finding: the paper's comparison, and every comparable pair among our rows.

    rows: finished rows with "protocol", "ablation", "head", "weighting", "mean", "std",
    "payload_flat" (the row's config payload flattened) and "source" (where it came from); CV
    rows optionally "objects" (experiments.paired.load_per_object), for the paired intervals.
    """
    results = []
    for f in FINDINGS:
        paper = compare(f.paper_better.mean, f.paper_worse.mean, f.metrics)
        ours = []
        for a in rows:
            if not _matches(a, f.better):
                continue
            for b in rows:
                if _matches(b, f.worse) and _cv(a) == _cv(b) and _comparable(a, b):
                    c = compare(a["mean"], b["mean"], f.metrics, a["std"], b["std"])
                    if _cv(a) and a.get("objects") and b.get("objects"):
                        paired = paired_comparison(a["objects"], b["objects"], f.metrics)
                        for m in f.metrics:
                            c[m]["paired"] = paired[m]
                    ours.append(
                        {
                            "better": a["source"],
                            "worse": b["source"],
                            "comparison": c,
                            "verdict": verdict(c),
                        }
                    )
        results.append(
            {
                "key": f.key,
                "statement": f.statement,
                "metrics": f.metrics,
                "paper": {"comparison": paper, "verdict": verdict(paper)},
                "ours": ours,
            }
        )
    return results
