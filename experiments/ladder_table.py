"""The diagnosis ladder's table: each rung beside the tactile probe of the same splits.

A rung is "below the probe" on a metric when its mean over seeds is worse than the probe's; the
verdict lists, per metric, the first rung (in ladder order) that falls below, so that the input it
adds is the suspect. The seeds share their splits between rungs and probe, so the per-seed
differences are paired: the table also gives how many seeds the rung beats the probe in.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

from experiments import tables

LADDER_METRICS = ("mass_acc", "friction_acc", "stiffness_pearson_r", "stiffness_mape")
PROBE_LABELS = {
    "baseline": "Majority class / constant stiffness",
    "tactile": "Probe: logistic / ridge on tactile summaries",
    "appearance": "Probe: logistic / ridge on appearance columns",
    "truth": "Ceiling: logistic / ridge on the simulator's true parameters",
}


def _better(metric: str, a: float, b: float) -> bool:
    """a is better than b on metric."""
    return a > b if tables.HIGHER_IS_BETTER[metric] else a < b


def probe_rows(probe: Mapping[str, Mapping]) -> list[dict]:
    """Row results (tables.lines_for's input) of the probe's feature sets, tactile first."""
    order = [k for k in ("tactile", "baseline", "appearance", "truth") if k in probe]
    return [
        {
            "label": PROBE_LABELS.get(k, k),
            "n_seeds": len(probe[k]["per_seed"]),
            "mean": probe[k]["mean"],
            "std": probe[k]["std"],
        }
        for k in order
    ]


def below_probe(row: Mapping, probe_row: Mapping) -> list[str]:
    """The metrics of LADDER_METRICS on which a rung's mean is worse than the probe's."""
    return [
        m for m in LADDER_METRICS if not _better(m, row["mean"][m], probe_row["mean"][m])
    ]


def seeds_beating(row: Mapping, probe_row: Mapping, metric: str) -> tuple[int, int]:
    """(seeds on which the rung beats the probe on `metric`, seeds compared), paired by seed."""
    pairs = [
        (r, p)
        for r, p in zip(row["per_seed"], probe_row["per_seed"])
        if r is not None and p is not None
    ]
    return sum(_better(metric, r[metric], p[metric]) for r, p in pairs), len(pairs)


def first_below(rows: Sequence[Mapping], probe_row: Mapping) -> dict[str, str | None]:
    """Per metric: the key of the first rung below the probe, None if every rung beats it."""
    out: dict[str, str | None] = {}
    for m in LADDER_METRICS:
        out[m] = next((r["key"] for r in rows if m in below_probe(r, probe_row)), None)
    return out


def ladder_markdown(results: Mapping) -> str:
    """The ladder table (rungs and probes, every column), then per rung the metrics below the
    tactile probe with the paired seed counts, and the first rung below it per metric."""
    rows, probe = results["rows"], results["probe"]
    # Probes rank with the rungs (one "ours" group) but are labelled as what they are.
    probes = [
        tables.TableLine(
            f"{p['label']} ({p['n_seeds']} seed{'' if p['n_seeds'] == 1 else 's'})",
            "ours",
            p["mean"],
            p["std"],
        )
        for p in probe_rows(probe)
    ]
    lines = tables.lines_for(rows, with_paper=False) + probes
    tactile = probe["tactile"]
    out = [
        "### Diagnosis ladder: each rung beside the tactile probe of the same splits",
        "",
        tables.markdown_table(lines, "Rung"),
        "",
        "| Rung | below the tactile probe on | seeds beating the probe (mass, friction, r, MAPE) |",
        "|---|---|---|",
    ]
    for r in rows:
        below = below_probe(r, tactile)
        counts = ", ".join(
            "{}/{}".format(*seeds_beating(r, tactile, m)) for m in LADDER_METRICS
        )
        out.append(f"| {r['label']} | {', '.join(below) or 'none'} | {counts} |")
    out.append("")
    labels = {r["key"]: r["label"] for r in rows}
    for m, key in first_below(rows, tactile).items():
        where = (
            f"first below the probe at **{labels[key]}**" if key else "every rung beats the probe"
        )
        out.append(f"- {m}: {where}")
    return "\n".join(out)
