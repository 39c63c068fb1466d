"""Tables in the paper's layout: every column of Tables II-IV, mean +- std, best marks.

Columns (paper order): mass accuracy and macro-F1; stiffness MAE and RMSE (N/mm), MAPE (%),
Pearson r, Within-10% and Within-20% (%); friction accuracy and macro-F1. Our rows show
mean +- sample std over seeds; the paper's rows show what the paper prints (std where it gives
one). In a table of several rows the best value of each column is **bold** and the second best
<ins>underlined</ins>, as in the paper; our rows and the paper's rows are ranked separately, each
among their own kind. Ranking uses the printed (rounded) means, so equal printed values share a
mark.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping, Sequence

COLUMNS = (
    # key, header, higher is better, decimals (the paper's)
    ("mass_acc", "Mass Acc ↑", True, 3),
    ("mass_f1", "Mass F1 ↑", True, 3),
    ("stiffness_mae", "Stiff. MAE ↓", False, 3),
    ("stiffness_rmse", "RMSE ↓", False, 3),
    ("stiffness_mape", "MAPE % ↓", False, 2),
    ("stiffness_pearson_r", "Pearson r ↑", True, 3),
    ("stiffness_within_10", "W10 % ↑", True, 2),
    ("stiffness_within_20", "W20 % ↑", True, 2),
    ("friction_acc", "Fric. Acc ↑", True, 3),
    ("friction_f1", "Fric. F1 ↑", True, 3),
)
COLUMN_KEYS = tuple(c[0] for c in COLUMNS)
HIGHER_IS_BETTER = {c[0]: c[2] for c in COLUMNS}


@dataclasses.dataclass(frozen=True)
class TableLine:
    """One printed row: a label, whose numbers ("ours" or "paper"), means and optional stds."""

    label: str
    source: str
    mean: Mapping[str, float]
    std: Mapping[str, float | None]


def _finite(x) -> bool:
    return x is not None and isinstance(x, (int, float)) and math.isfinite(x)


def _fmt(x, decimals: int) -> str:
    return f"{x:.{decimals}f}" if _finite(x) else "n/a"


def rank_marks(lines: Sequence[TableLine]) -> list[dict[str, str | None]]:
    """Per line and column: "best", "second" or None (only among >= 2 lines with values)."""
    marks: list[dict[str, str | None]] = [dict.fromkeys(COLUMN_KEYS) for _ in lines]
    if len(lines) < 2:
        return marks
    for key, _, higher, decimals in COLUMNS:
        shown = [
            round(ln.mean.get(key), decimals) if _finite(ln.mean.get(key)) else None for ln in lines
        ]
        distinct = sorted({v for v in shown if v is not None}, reverse=higher)
        for i, v in enumerate(shown):
            if v is None:
                continue
            if v == distinct[0]:
                marks[i][key] = "best"
            elif len(distinct) > 1 and v == distinct[1]:
                marks[i][key] = "second"
    return marks


def cell(mean, std, decimals: int, mark: str | None) -> str:
    text = _fmt(mean, decimals)
    if _finite(mean) and _finite(std):
        text += f" ± {std:.{decimals}f}"
    if mark == "best":
        return f"**{text}**"
    if mark == "second":
        return f"<ins>{text}</ins>"
    return text


def markdown_table(
    lines: Sequence[TableLine], first_header: str = "Setting", columns: Sequence[str] | None = None
) -> str:
    """A markdown table of every column (or of `columns`, keys of COLUMNS, in table order); marks
    ranked within "ours" and within "paper" lines."""
    marks: list[dict] = [{} for _ in lines]
    for source in ("ours", "paper"):
        idx = [i for i, ln in enumerate(lines) if ln.source == source]
        for i, m in zip(idx, rank_marks([lines[i] for i in idx])):
            marks[i] = m
    shown = [c for c in COLUMNS if columns is None or c[0] in columns]
    header = "| " + " | ".join([first_header] + [c[1] for c in shown]) + " |"
    rule = "|" + "|".join(["---"] + ["---:"] * len(shown)) + "|"
    body = []
    for ln, m in zip(lines, marks):
        cells = [cell(ln.mean.get(k), ln.std.get(k), d, m.get(k)) for k, _, _, d in shown]
        body.append("| " + " | ".join([ln.label] + cells) + " |")
    return "\n".join([header, rule, *body])


def lines_for(rows: Sequence[Mapping], with_paper: bool = True) -> list[TableLine]:
    """Table lines from row results (`runner` results.json "rows" entries): ours, then the paper's.

    Each row result has "label", "n_seeds", "mean", "std" and optionally "paper" (a dict with
    "label", "table", "mean", "std").
    """
    lines = []
    for r in rows:
        seeds = r.get("n_seeds")
        # a CV row's seeds each pool the test folds of K models (experiments.cross_validation)
        folds = f" x {r['cv']['folds']} folds" if r.get("cv") else ""
        lines.append(
            TableLine(
                f"{r['label']} — ours ({seeds} seed{'s' * (seeds != 1)}{folds})",
                "ours",
                r["mean"],
                r["std"],
            )
        )
    if with_paper:
        for r in rows:
            paper = r.get("paper")
            if paper:
                lines.append(
                    TableLine(
                        f"{paper['label']} — paper ({paper['table']})",
                        "paper",
                        paper["mean"],
                        paper["std"],
                    )
                )
    return lines


LEGEND = (
    "Accuracies and macro-F1 as fractions; stiffness MAE and RMSE in N/mm; MAPE, "
    "Within-10% (W10) and Within-20% (W20) in percent. Ours: mean ± sample std over seeds "
    "(window level, accuracy episode-balanced). Paper: as printed in the paper (std only "
    "where it gives one). With several rows, **bold** = best, <ins>underlined</ins> = "
    "second best, ranked among ours and among the paper's rows separately."
)


def source_lines(results: dict) -> list[str]:
    """A combined run's (experiments.combine_runs) sources as markdown bullets: per run, its
    rows, command, device and wall time; then the table's rows that no run had."""
    lines = []
    for s in results["combined_from"]:
        lines.append(
            f"- Row{'s' if len(s['rows']) > 1 else ''} {', '.join(f'`{k}`' for k in s['rows'])}"
            f" from `{s['run']}`: `{s['command']}`;"
            f" {s['device']}; {s['wall_time_s']:.0f} s over {s['invocations']} invocation(s);"
            f" finished {s['finished']}; source {s['source'] or 'unknown'}"
            f"{' (with local changes)' if s.get('source_dirty') else ''}"
        )
    if results.get("rows_not_run"):
        lines.append(f"- Not run: {', '.join(f'`{k}`' for k in results['rows_not_run'])}")
    return lines
