"""The grasping experiment's tables, findings and figures, from its trials (no simulation here).

- Outcomes per method, condition and split: clean / over-force / failure rates with Wilson 95 %
  intervals (`vitacphys_jax.policy.grasp_metrics.outcome_rates`), beside the teleoperation
  demonstrations' own outcomes.
- Table VI (paper: "Normalized grasping force comparison"): for each pair (ours vs a baseline)
  and split, on the objects both grasp cleanly at least once, the per-object mean normalised
  grasp signal g-bar against the teleoperation reference (mean g-bar of the object's clean
  teleoperation demonstrations): absolute error (per trial, the paper's E_force), Pearson r,
  pairwise ordering accuracy (ties excluded, as the paper's text says) and the retained share.
- The force trend: mean grasp force in N (clean trials) by ground-truth class of mass,
  stiffness (its 10 quantile bins in thirds: 0-3, 4-6, 7-9) and friction.
- Findings: the paper's claims tested on these trials. Clean-success differences between two
  methods are paired (every method grasps the same scenes): the mean over objects of the
  per-object difference in clean rate, with a normal 95 % interval over objects; with the
  predictor in the loop (condition "pred") also ours with GT against ours with predicted
  properties. "Larger on OOD than ID" compares the two splits' differences (independent object
  sets, variances added); "force closer to teleoperation" is the paired per-object difference of
  the absolute errors with a t interval. A claim holds only where its interval excludes zero.
- The predictor in the loop: its final voted classes per trial against the ground truth (mass
  and friction accuracy, stiffness bin exact and within one bin), over the trials it voted in.
"""

from __future__ import annotations

from pathlib import Path
from statistics import NormalDist

import numpy as np

from experiments.run_record import write_json

# Two-sided 95 %; from the standard library, so that the results generator that renders these
# findings imports no JAX.
Z95 = NormalDist().inv_cdf(0.975)

# Paper, Table VI (tex: tab:grasp_force): (split) -> method -> (abs err, r, pairwise); retained.
PAPER_TABLE6 = {
    ("act", "ID"): {"act": (0.040, 0.889, 0.852), "phys": (0.035, 0.862, 0.843), "kept": "37/40"},
    ("act", "OOD"): {"act": (0.076, 0.438, 0.639), "phys": (0.061, 0.852, 0.806), "kept": "8/12"},
    ("vitacformer", "ID"): {
        "vitacformer": (0.077, 0.503, 0.733),
        "phys": (0.044, 0.851, 0.844),
        "kept": "17/40",
    },
    ("vitacformer", "OOD"): {
        "vitacformer": (0.116, 0.637, 0.667),
        "phys": (0.065, 0.915, 0.833),
        "kept": "4/12",
    },
}
NAMES = {"phys": "Ours", "act": "ACT", "vitacformer": "ViTacFormer-style", "teleop": "Teleop"}
CONDITIONS = {
    "gt": "GT properties",
    "none": "-",
    "pred": "predicted properties",
    "reversed": "reversed properties (control)",
}
SPLITS = ("ID", "OOD")
CLEAN = 0


def _split(ood) -> np.ndarray:
    return np.where(np.asarray(ood, bool), "OOD", "ID")


def stiffness_third(bin_) -> np.ndarray:
    """L/M/H (0/1/2) of the 10 stiffness quantile bins: 0-3, 4-6, 7-9."""
    return np.digitize(np.asarray(bin_), [4, 7])


def _teleop_gbar(episodes) -> dict[str, float]:
    """Per object: mean normalised g-bar of its clean demonstrations."""
    ids = np.asarray(episodes.object_id)
    return {
        obj: float(np.mean(episodes.gbar[(ids == obj) & episodes.clean]))
        for obj in sorted(set(ids[episodes.clean]))
    }


def paired_clean_difference(a: dict, b: dict) -> dict:
    """Mean over objects of (clean rate of a - clean rate of b) on the same objects, with a
    normal 95 % interval from the objects' spread (NaN interval for < 2 objects)."""
    objs = sorted(set(a["object_id"]))
    diffs = []
    for obj in objs:
        ra = np.mean(a["outcome"][a["object_id"] == obj] == CLEAN)
        rb = np.mean(b["outcome"][b["object_id"] == obj] == CLEAN)
        diffs.append(ra - rb)
    d = np.asarray(diffs, float)
    mean = float(d.mean()) if d.size else float("nan")
    half = Z95 * float(d.std(ddof=1)) / np.sqrt(d.size) if d.size > 1 else float("nan")
    return {"mean": mean, "low": mean - half, "high": mean + half, "n_objects": int(d.size)}


def predictor_accuracy(episodes, trials) -> list[dict]:
    """The predictor's accuracy in the loop, per split and over all ("all"): each trial's final
    voted (mass class, stiffness bin, friction class) against the object's ground truth.

    Trials in which the predictor never voted (no detected contact) are counted (`n` minus
    `n_voted`) but not scored. Returns [] without "pred" trials (or without their votes).
    """
    t = trials.get(("phys", "pred"))
    if t is None or "pred_mass_class" not in t:
        return []
    truth = np.array(
        [episodes.objects.props[episodes.objects.index(o)] for o in t["object_id"]]
    ).reshape(-1, 3)
    pred = np.stack(
        [t["pred_mass_class"], t["pred_stiffness_bin"], t["pred_friction_class"]], axis=1
    )
    voted = np.asarray(t["pred_n_votes"]) > 0
    split = _split(t["ood"])
    rows = []
    for name in ("all", *SPLITS):
        sel = np.ones(len(split), bool) if name == "all" else split == name
        if not sel.any():
            continue
        ok = sel & voted
        n = int(ok.sum())

        def acc(hit, ok=ok, n=n):
            return float(np.mean(hit[ok])) if n else float("nan")

        rows.append(
            {
                "split": name,
                "n": int(sel.sum()),
                "n_voted": n,
                "mass_acc": acc(pred[:, 0] == truth[:, 0]),
                "friction_acc": acc(pred[:, 2] == truth[:, 2]),
                "stiffness_bin_exact": acc(pred[:, 1] == truth[:, 1]),
                "stiffness_bin_within_one": acc(np.abs(pred[:, 1] - truth[:, 1]) <= 1),
            }
        )
    return rows


def _subset(t: dict, mask: np.ndarray) -> dict:
    return {k: v[mask] for k, v in t.items() if isinstance(v, np.ndarray)}


def build(config, episodes, trials, train_records, object_ids) -> dict:
    """Every number of the report as a JSON-able dict, and its markdown (`table_md`)."""
    from vitacphys_jax.policy import grasp_metrics

    outcome_rows = []
    teleop_split = _split(episodes.ood)
    codes = np.array(
        [{"clean": 0, "over_force": 1, "failure": 2}[o] for o in episodes.outcome], int
    )
    for split, rates in grasp_metrics.outcome_rates(codes, teleop_split).items():
        outcome_rows.append(_rate_row("teleop", "demonstrations", split, rates))
    by_split = {}
    for (method, condition), t in trials.items():
        split = _split(t["ood"])
        by_split[(method, condition)] = {s: _subset(t, split == s) for s in SPLITS}
        for s, rates in grasp_metrics.outcome_rates(t["outcome"], split).items():
            outcome_rows.append(_rate_row(method, condition, s, rates))

    gbar_ref = _teleop_gbar(episodes)
    table6 = []
    ours = trials.get(("phys", "gt"))
    for base in ("act", "vitacformer"):
        other = trials.get((base, "none"))
        if ours is None or other is None:
            continue
        for s in SPLITS:
            a, b = by_split[("phys", "gt")][s], by_split[(base, "none")][s]
            if not a["object_id"].size:
                continue
            fa, fb = grasp_metrics.force_agreement(
                a["gbar"],
                a["outcome"] == CLEAN,
                b["gbar"],
                b["outcome"] == CLEAN,
                a["object_id"],
                gbar_ref,
                object_ids_B=b["object_id"],
                method_ties="exclude",
            )
            for method, f in (("phys", fa), (base, fb)):
                table6.append(
                    {
                        "comparison": f"{NAMES[base]} vs. Ours",
                        "split": s,
                        "method": method,
                        "retained": f"{f.n_retained}/{f.n_evaluated}",
                        "retained_ratio": f.retained_ratio,
                        "abs_err": f.abs_err_trials,
                        "abs_err_objects": f.abs_err,
                        "pearson_r": f.pearson_r,
                        "pairwise": f.pairwise,
                        "n_pairs": f.n_pairs,
                        "paper": PAPER_TABLE6.get((base, s), {}).get(method),
                        "paper_retained": PAPER_TABLE6.get((base, s), {}).get("kept"),
                        "objects": list(f.objects),
                        "abs_err_by_object": f.abs_err_by_object.tolist(),
                    }
                )

    trend = force_trends(episodes, trials)
    props = {o: episodes.objects.props[i] for i, o in enumerate(episodes.objects.object_id)}
    findings = evaluate_findings(by_split, table6, props)
    results = {
        "config": config,
        "outcomes": outcome_rows,
        "table6": table6,
        "force_trend": trend,
        "findings": findings,
        "training": {
            m: {
                "train_s": r["train_s"],
                "selected_epochs": r["selected_epochs"],
                "final_val_l1": (r["history"][-1].get("val_l1") if r["history"] else None),
            }
            for m, r in train_records.items()
        },
        "eval_s": {f"{m}/{c}": float(t["eval_s"]) for (m, c), t in trials.items()},
    }
    in_loop = predictor_accuracy(episodes, trials)
    if in_loop:
        results["predictor_in_loop"] = in_loop
    results["table_md"] = markdown(results)
    return results


def _rate_row(method, condition, split, rates) -> dict:
    def r(rate):
        return {"k": rate.k, "rate": rate.rate, "low": rate.low, "high": rate.high}

    return {
        "method": method,
        "condition": condition,
        "split": split,
        "n": rates.n,
        "clean": r(rates.clean),
        "over_force": r(rates.over_force),
        "total": r(rates.total),
        "failure": r(rates.failure),
    }


def force_trends(episodes, trials) -> dict:
    """{property: {method: [mean N per L/M/H]}} over clean trials (teleop: clean demos)."""
    from vitacphys_jax.policy import grasp_metrics

    props = {obj: episodes.objects.props[i] for i, obj in enumerate(episodes.objects.object_id)}

    def bins(object_ids, which):
        p = np.array([props[o] for o in object_ids]).reshape(-1, 3)
        return stiffness_third(p[:, 1]) if which == 1 else p[:, which]

    out = {}
    clean = episodes.clean
    tele_ids = np.asarray(episodes.object_id)[clean]
    tele_f = np.asarray(episodes.gbar_n)[clean]
    for which, name in enumerate(("mass", "stiffness", "friction")):
        row = {}
        mean, count = grasp_metrics.force_trend(tele_f, bins(tele_ids, which))
        row["teleop"] = {"mean_n": mean.tolist(), "count": count.tolist()}
        for (method, condition), t in trials.items():
            if condition == "reversed":  # told other properties: not a trend of the objects'
                continue
            sel = t["outcome"] == CLEAN
            mean, count = grasp_metrics.force_trend(
                t["gbar_n"][sel], bins(t["object_id"][sel], which)
            )
            row[f"{method}/{condition}"] = {"mean_n": mean.tolist(), "count": count.tolist()}
        out[name] = row
    return out


def token_control(gt: dict, rev: dict, props: dict) -> dict:
    """Does ours' grip follow its property token? Over paired trials (same scenes, told the GT or
    the reversed properties) whose g-bar in N is finite in both: the mean |change| of the grasp
    force, and Pearson r (with its p-value) between the change of the told mass class (2 - 2m)
    and the change of the force; a policy that reads the token grips harder when told heavier."""
    import scipy.stats

    ok = np.isfinite(gt["gbar_n"]) & np.isfinite(rev["gbar_n"])
    if not np.array_equal(gt["object_id"], rev["object_id"]):
        raise ValueError("token_control: the two conditions' trials are not paired")
    d_force = (rev["gbar_n"] - gt["gbar_n"])[ok]
    d_mass = np.array([2 - 2 * int(props[o][0]) for o in gt["object_id"][ok]], float)
    out = {"n_pairs": int(ok.sum()), "mean_abs_change_n": float(np.mean(np.abs(d_force)))}
    if ok.sum() >= 3 and np.ptp(d_mass) > 0:
        res = scipy.stats.pearsonr(d_mass, d_force)
        out.update(r=float(res.statistic), p=float(res.pvalue))
    return out


def _verdict(low: float, high: float) -> str:
    """holds / refuted / unclear of a claim "difference > 0" from its 95 % interval."""
    if not (np.isfinite(low) and np.isfinite(high)):
        return "unclear"
    return "holds" if low > 0 else ("refuted" if high < 0 else "unclear")


def gap_finding(diff_id: dict, diff_ood: dict) -> dict:
    """Is ours' clean-rate advantage over ACT larger on OOD than on ID? The two splits hold other
    objects, so their paired differences (`paired_clean_difference`) are independent: the gap's
    normal 95 % interval adds their variances."""
    gap = diff_ood["mean"] - diff_id["mean"]
    se = [(d["high"] - d["low"]) / (2 * Z95) for d in (diff_id, diff_ood)]
    half = Z95 * float(np.hypot(*se))
    return {
        "claim": "Ours' advantage over ACT in clean success is larger on OOD than ID",
        "numbers": {"ood_minus_id": gap, "low": gap - half, "high": gap + half},
        "verdict": _verdict(gap - half, gap + half),
    }


def force_findings(table6: list[dict]) -> list[dict]:
    """Ours' OOD force closer to teleoperation than ACT's: the paired per-object difference of
    the absolute errors (ours - ACT) over the objects both grasp cleanly, with a t 95 % interval
    (a handful of objects). Rows without per-object errors (records from before they were kept)
    cannot be tested."""
    import scipy.stats

    rows = {(r["comparison"], r["split"], r["method"]): r for r in table6}
    a, b = rows.get(("ACT vs. Ours", "OOD", "phys")), rows.get(("ACT vs. Ours", "OOD", "act"))
    if a is None or b is None:
        return []
    numbers = {"ours": a["abs_err"], "act": b["abs_err"], "retained": a["retained"]}
    claim = (
        "On OOD objects both grasp cleanly, ours' force is closer to teleoperation than ACT's "
        "(Table VI abs. err.)"
    )
    if not (np.isfinite(a["abs_err"]) and np.isfinite(b["abs_err"])):
        return [{"claim": claim, "numbers": numbers, "verdict": "no common clean object"}]
    if "abs_err_by_object" not in a or "abs_err_by_object" not in b:
        verdict = "untested (this record keeps no per-object errors)"
        return [{"claim": claim, "numbers": numbers, "verdict": verdict}]
    if a["objects"] != b["objects"]:
        raise ValueError("force_findings: the two Table VI rows retain other objects")
    d = np.asarray(a["abs_err_by_object"]) - np.asarray(b["abs_err_by_object"])
    mean = float(d.mean())
    half = (
        float(scipy.stats.t.ppf(0.975, d.size - 1) * d.std(ddof=1) / np.sqrt(d.size))
        if d.size > 1
        else float("nan")
    )
    numbers.update(ours_minus_act=mean, low=mean - half, high=mean + half)
    # The claim is "ours' error is smaller": the difference below 0.
    return [{"claim": claim, "numbers": numbers, "verdict": _verdict(-mean - half, -mean + half)}]


def revise_findings(results: dict) -> dict:
    """`results` with the two findings above recomputed from its stored numbers (the ID and OOD
    clean-rate differences, the Table VI rows), so that a record made before they carried an
    interval is reported by the current rule; a current record comes back unchanged."""
    findings = list(results["findings"])
    diff = {
        f["claim"].rsplit(" on ", 1)[1]: f["numbers"]
        for f in findings
        if f["claim"].startswith("Ours (GT properties) grasps cleanly more often than ACT on ")
    }
    revised = {}
    if "ID" in diff and "OOD" in diff:
        g = gap_finding(diff["ID"], diff["OOD"])
        revised[g["claim"]] = g
    for f in force_findings(results["table6"]):
        revised[f["claim"]] = f
    return {**results, "findings": [revised.get(f["claim"], f) for f in findings]}


def evaluate_findings(by_split, table6, props=None) -> list[dict]:
    """The paper's grasping claims, each with its numbers and a verdict."""
    out = []
    ours, act = by_split.get(("phys", "gt")), by_split.get(("act", "none"))
    if ours is not None and act is not None:
        diff = {
            s: paired_clean_difference(ours[s], act[s]) for s in SPLITS if ours[s]["outcome"].size
        }
        for s, d in diff.items():
            out.append(
                {
                    "claim": f"Ours (GT properties) grasps cleanly more often than ACT on {s}",
                    "numbers": d,
                    "verdict": _verdict(d["low"], d["high"]),
                }
            )
        if "ID" in diff and "OOD" in diff:
            out.append(gap_finding(diff["ID"], diff["OOD"]))
    out += force_findings(table6)
    rev = by_split.get(("phys", "reversed"))
    if rev is not None and by_split.get(("phys", "gt")) is not None and props is not None:
        both = {
            k: np.concatenate([by_split[("phys", "gt")][s][k] for s in SPLITS])
            for k in ("object_id", "gbar_n")
        }
        told = {
            k: np.concatenate([rev[s][k] for s in SPLITS]) for k in ("object_id", "gbar_n")
        }
        c = token_control(both, told, props)
        r, p = c.get("r", float("nan")), c.get("p", float("nan"))
        significant = np.isfinite(p) and p < 0.05
        out.append(
            {
                "claim": "Ours reads its property token: told reversed properties, it grips "
                "harder where told heavier (control, not a paper claim)",
                "numbers": c,
                "verdict": ("holds" if r > 0 else "refuted") if significant else "not shown",
            }
        )
    gt, pred = by_split.get(("phys", "gt")), by_split.get(("phys", "pred"))
    if gt is not None and pred is not None:
        # Paired as ours vs ACT: both conditions grasp the same scenes (same trial keys).
        for s in SPLITS:
            if not gt[s]["outcome"].size:
                continue
            d = paired_clean_difference(gt[s], pred[s])
            out.append(
                {
                    "claim": "Ground-truth properties give higher success than predicted ones "
                    f"on {s} (clean rate)",
                    "numbers": d,
                    "verdict": _verdict(d["low"], d["high"]),
                }
            )
    else:
        out.append(
            {
                "claim": "Ground-truth properties give higher success than predicted ones",
                "numbers": {},
                "verdict": "not run (no predictor-in-the-loop trials: --predictor RUN_DIR)",
            }
        )
    return out


def _pct(r: dict) -> str:
    if not np.isfinite(r["rate"]):
        return "-"
    return f"{100 * r['rate']:.1f} [{100 * r['low']:.0f}, {100 * r['high']:.0f}]"


def _f(x, digits=3) -> str:
    return "-" if x is None or not np.isfinite(x) else f"{x:.{digits}f}"


def markdown(results: dict) -> str:
    cfg = results["config"]
    lines = [
        (
            f"Grasping ({cfg['preset']} preset; {cfg['n_train']} training demonstrations; "
            f"{cfg['n_objects']} objects x {cfg['trials_per_object']} trials per method and "
            f"seed; seeds {cfg['seeds']})"
        ),
        "",
        (
            "| Method | Condition | Split | Trials | Clean % [95 % CI] | Over-force % | Total % "
            "| Failure % |"
        ),
        "|---|---|---|---:|---:|---:|---:|---:|",
    ]
    for r in results["outcomes"]:
        lines.append(
            f"| {NAMES[r['method']]} | {CONDITIONS.get(r['condition'], r['condition'])} | "
            f"{r['split']} | {r['n']} | {_pct(r['clean'])} | {_pct(r['over_force'])} | "
            f"{_pct(r['total'])} | {_pct(r['failure'])} |"
        )
    if results["table6"]:
        lines += [
            "",
            (
                "Table VI (normalised grasp signal g-bar against teleoperation; objects both "
                "methods grasp cleanly; paper in parentheses)"
            ),
            "",
            "| Comparison | Split | Method | Retained | Abs. err. | Pearson r | Pairwise |",
            "|---|---|---|---:|---:|---:|---:|",
        ]
        for r in results["table6"]:
            p = r["paper"] or (None, None, None)
            kept = f" ({r['paper_retained']})" if r["paper_retained"] else ""
            lines.append(
                f"| {r['comparison']} | {r['split']} | {NAMES[r['method']]} | "
                f"{r['retained']}{kept} | {_f(r['abs_err'])} ({_f(p[0])}) | "
                f"{_f(r['pearson_r'])} ({_f(p[1])}) | {_f(r['pairwise'])} ({_f(p[2])}) |"
            )
    if results.get("predictor_in_loop"):
        lines += [
            "",
            (
                "Predictor in the loop (ours, predicted properties): each trial's final voted "
                "classes against the ground truth, over the trials with votes"
            ),
            "",
            (
                "| Split | Trials | Voted | Mass acc. | Friction acc. | Stiffness bin exact "
                "| Within one bin |"
            ),
            "|---|---:|---:|---:|---:|---:|---:|",
        ]
        for r in results["predictor_in_loop"]:
            lines.append(
                f"| {r['split']} | {r['n']} | {r['n_voted']} | {_f(r['mass_acc'])} | "
                f"{_f(r['friction_acc'])} | {_f(r['stiffness_bin_exact'])} | "
                f"{_f(r['stiffness_bin_within_one'])} |"
            )
    lines += ["", "Findings", ""]
    for f in results["findings"]:
        nums = ", ".join(
            f"{k} {_f(v) if isinstance(v, float) else v}" for k, v in f["numbers"].items()
        )
        lines.append(f"- {f['claim']}: **{f['verdict']}**" + (f" ({nums})" if nums else ""))
    return "\n".join(lines) + "\n"


def write_outputs(out: Path, results: dict, trials, episodes, trained) -> None:
    """results.json and the PNG figures beside it."""
    write_json(out / "results.json", results)
    plot_outcomes(results, out / "outcomes.png")
    plot_force_trend(results, out / "force_trend.png")
    histories = {m: t["record"]["history"] for m, t in trained.items()}
    plot_training(histories, out / "training_curves.png")


def plot_outcomes(results: dict, path: Path) -> None:
    """Stacked clean / over-force / failure bars per method, condition and split."""
    import matplotlib.pyplot as plt

    from experiments.plots import save_figure

    rows = results["outcomes"]
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.4), sharey=True)
    for ax, split in zip(axes, SPLITS):
        sel = [r for r in rows if r["split"] == split]
        labels = [f"{NAMES[r['method']]}\n{CONDITIONS.get(r['condition'], '')}" for r in sel]
        x = np.arange(len(sel))
        bottom = np.zeros(len(sel))
        for key, colour, name in (
            ("clean", "#54a24b", "clean"),
            ("over_force", "#f58518", "over-force"),
            ("failure", "#e45756", "failure"),
        ):
            v = np.array([100 * r[key]["rate"] for r in sel])
            ax.bar(x, v, bottom=bottom, color=colour, label=name)
            bottom += v
        lo = np.array([100 * r["clean"]["low"] for r in sel])
        hi = np.array([100 * r["clean"]["high"] for r in sel])
        mid = np.array([100 * r["clean"]["rate"] for r in sel])
        ax.errorbar(x, mid, yerr=[mid - lo, hi - mid], fmt="none", ecolor="k", capsize=3)
        ax.set_xticks(x, labels, fontsize=7)
        ax.set_title(f"{split} objects")
    axes[0].set_ylabel("trials (%)")
    axes[1].legend(fontsize=7, loc="lower right")
    fig.tight_layout()
    save_figure(fig, path)


def plot_force_trend(results: dict, path: Path) -> None:
    """Mean grasp force (N) by ground-truth L/M/H class, per property, teleop and methods."""
    import matplotlib.pyplot as plt

    from experiments.plots import save_figure

    fig, axes = plt.subplots(1, 3, figsize=(10, 3.2))
    for ax, (prop, row) in zip(axes, results["force_trend"].items()):
        for name, v in row.items():
            method = name.split("/")[0]
            label = NAMES.get(method, name) + (" (pred.)" if name.endswith("/pred") else "")
            ax.plot(["L", "M", "H"], v["mean_n"], marker="o", label=label)
        ax.set_title(prop)
        ax.set_ylabel("grasp force (N)")
    axes[0].legend(fontsize=7)
    fig.tight_layout()
    save_figure(fig, path)


def plot_training(histories: dict, path: Path) -> None:
    """Training loss and validation action L1 per method (mean over seeds)."""
    import matplotlib.pyplot as plt

    from experiments.plots import save_figure

    fig, axes = plt.subplots(1, 2, figsize=(8, 3))
    for method, hist in histories.items():
        epochs = [h["epoch"] for h in hist]
        axes[0].plot(epochs, [np.mean(h["train"]["loss/l1"]) for h in hist], label=NAMES[method])
        if hist and "val_l1" in hist[0]:
            axes[1].plot(epochs, [np.mean(h["val_l1"]) for h in hist], label=NAMES[method])
    axes[0].set_title("training action L1")
    axes[1].set_title("validation action L1 (deployed, z = 0)")
    for ax in axes:
        ax.set_xlabel("period")
    axes[0].legend(fontsize=7)
    fig.tight_layout()
    save_figure(fig, path)
