"""Generate RESULTS.md from run folders: every number comes from a run's results.json.

    python -m experiments.results_md runs/heldout runs/table2 ... [--out RESULTS.md] [--archive DIR]

For each finished run: its table (ours beside the paper's, paper layout), the command, the
device (card, or CPU model and cores), the preset, seeds and epochs, the wall time and the
dataset. Then the paper's findings, each checked against every comparable pair of our rows
(experiments.findings): the verdict is computed, never typed; for pairs of rows of the object-level
cross-validation with the paired per-object difference and its interval (experiments.paired, from
the rows' metrics_seed*.json). Unfinished runs are listed as such with no numbers.

Run folders hold checkpoints and stay outside git, so `--archive DIR` first copies each finished
run's record (results.json, config.json, phases.json, and each row's metrics_seed*.json with its
per-epoch history and its row_result.json; machine paths shortened) into DIR/<run>/ and writes
the file from those copies: with DIR in git, RESULTS.md can be regenerated on any checkout
(`python -m experiments.results_md results/* --notes docs/results_notes.md`), and an archived
record's rows can be taken by `--reuse` or `experiments.combine_runs --reuse` like a run's.
"""

from __future__ import annotations

import argparse
import re
import shlex
import sys
from pathlib import Path

from data_pipeline.splits import OBJECT_CV
from experiments import paired, tables
from experiments.findings import evaluate_findings
from experiments.ladder_table import ladder_markdown
from experiments.run_record import (
    flatten,
    read_json,
    row_folders,
    utc_now,
    write_json,
    write_text,
)


def _run_rows(run_dir: Path, results: dict, config: dict) -> list[dict]:
    rows = []
    for r in results["rows"]:
        # a Table V training's OOD test row is recorded under the training's key
        payload = config["rows"][r.get("trained_as", r["key"])]["payload"]
        rows.append(
            {
                **r,
                "payload_flat": flatten(payload),
                "name": f"{run_dir.name}/{r['key']}",
                "context": f"({results['preset']}, {results['device']['label']})",
                # the per-object scores of a CV row, for the findings' paired intervals
                "objects": paired.load_per_object(paired.row_folder(run_dir, r["key"]), r)
                if r.get("protocol") == OBJECT_CV
                else None,
            }
        )
    return rows


def _unique_rows(rows: list[dict]) -> list[dict]:
    """One row per training (fingerprint), named by every table it appears in, with a source."""
    by_run: dict = {}
    for r in rows:
        # a Table V training's ID and OOD rows share its fingerprint but are two test sets
        key = (r.get("fingerprint"), r.get("split")) if r.get("fingerprint") else id(r)
        if key in by_run:
            by_run[key]["names"].append(r["name"])
        else:
            by_run[key] = {**r, "names": [r["name"]]}
    return [{**r, "source": f"{' = '.join(r['names'])} {r['context']}"} for r in by_run.values()]


def _portable(command: str) -> str:
    """The command with absolute paths shortened to their last part (RESULTS.md is committed, and
    machine paths mean nothing elsewhere)."""
    words = shlex.split(command)
    return shlex.join(f"<...>/{Path(w).name}" if w.startswith(("/", "~")) else w for w in words)


# An absolute path inside a string (a command, a dataset folder), not a ratio such as "N/mm".
_ABSOLUTE_PATH = re.compile(r"(?<![\w.:<>~-])(?:~|/)[^\s'\"]*")
RECORD_FILES = ("results.json", "config.json", "phases.json")
# Per row: the per-seed metrics, and the row's result with its fingerprint, so that an archived
# record can stand in for the run with `--reuse` (a later session trains only the missing rows).
ROW_RECORD_GLOBS = ("metrics_seed*.json", "row_result.json")


def _portable_json(value):
    """A JSON tree with every absolute path shortened to `<...>/<last part>`."""
    if isinstance(value, str):
        return _ABSOLUTE_PATH.sub(lambda m: f"<...>/{Path(m.group(0)).name}", value)
    if isinstance(value, list):
        return [_portable_json(v) for v in value]
    if isinstance(value, dict):
        return {k: _portable_json(v) for k, v in value.items()}
    return value


def archive_run(run_dir: Path, archive_dir: Path) -> Path:
    """Copy a finished run's record into `archive_dir/<run name>/` (paths made portable).

    Raises FileExistsError when another run of the same name is archived there already, so
    that two runs never overwrite each other's record silently.
    """
    target = archive_dir / run_dir.name
    if target.resolve() == run_dir.resolve():
        return target
    if (target / "results.json").exists():
        theirs = read_json(target / "config.json").get("created")
        mine = read_json(run_dir / "config.json").get("created")
        if theirs != mine:
            raise FileExistsError(
                f"{target}: holds the record of another run named {run_dir.name!r} (created "
                f"{theirs}, this one {mine}); rename one of the run folders"
            )
    for name in RECORD_FILES:
        if (run_dir / name).exists():
            write_json(target / name, _portable_json(read_json(run_dir / name)))
    # Each row's per-seed metrics (test metrics, split, per-epoch history: what the notes quote
    # about training) and result are small; the checkpoints, predictions and plots stay in the
    # run folder.
    # (a Table V row's OOD test files are in its ood/ subfolder)
    folders = row_folders(run_dir)
    folders += [f / "ood" for f in folders if (f / "ood").is_dir()]
    for folder in folders:
        for pattern in ROW_RECORD_GLOBS:
            for path in sorted(folder.glob(pattern)):
                rel = path.relative_to(run_dir)
                write_json(target / rel, _portable_json(read_json(path)))
    return target


def _fmt(x, metric) -> str:
    decimals = {c[0]: c[3] for c in tables.COLUMNS}[metric]
    return "n/a" if x is None else f"{x:.{decimals}f}"


def _spread(c: dict) -> str:
    """A CV pair's paired interval, else the seed-spread flag of the held-out protocol."""
    if "paired" in c:
        return f" ({paired.describe(c['paired'])})"
    return " (within seed spread)" if c["within_spread"] else ""


def _finding_lines(found: list[dict]) -> list[str]:
    lines = [
        "## The paper's findings, checked",
        "",
        (
            "Each verdict is computed from the means above (agrees: every listed metric moves "
            'in the paper\'s direction). "within seed spread" marks a difference no larger '
            "than the larger seed std of the two rows."
        ),
        "",
    ]
    if any("paired" in c for f in found for o in f["ours"] for c in o["comparison"].values()):
        lines[-1:] = [
            "",
            (
                "For rows of our object-level cross-validation (every non-OOD object tested once "
                "per seed), the paired per-object difference is the mean over objects of the "
                "first row's score minus the second's (each object's score averaged over its "
                f"windows and seeds), with a {round(paired.CONFIDENCE * 100)}% "
                f"{paired.METHOD}; it is resolved when the interval excludes 0."
            ),
            "",
        ]
    for f in found:
        metrics = ", ".join(f["metrics"])
        pc = f["paper"]["comparison"]
        paper_nums = "; ".join(
            f"{m} {_fmt(c['better'], m)} vs {_fmt(c['worse'], m)}" for m, c in pc.items()
        )
        lines.append(f"- **{f['statement']}** ({metrics}). Paper: {paper_nums}.")
        if not f["ours"]:
            lines.append("  - Ours: not run (no comparable pair of rows among the runs given).")
        for o in f["ours"]:
            nums = "; ".join(
                f"{m} {_fmt(c['better'], m)} vs {_fmt(c['worse'], m)}" + _spread(c)
                for m, c in o["comparison"].items()
            )
            lines.append(
                f"  - Ours, {o['better']} vs {o['worse']}: {nums}: "
                f"**{o['verdict']}** with the paper."
            )
    return lines


def _run_section(run_dir: Path, results: dict, config: dict) -> list[str]:
    ds, dev = results["dataset"], results["device"]
    epochs = sorted({row["payload"]["train"]["epochs"] for row in config["rows"].values()})
    src = config.get("source", {})
    lines = [f"## {results.get('title', results['script'])} ({run_dir.name})", ""]
    lines.append(
        tables.markdown_table(
            tables.lines_for(results["rows"]),
            "Setting"
            if results["script"] in ("heldout", "in_distribution", "one_shot", "table2")
            else "Experiment",
        )
    )
    if results.get("probe"):  # the diagnosis ladder: its rungs beside the probe of its splits
        lines += ["", ladder_markdown(results)]
    dataset = (
        f"- Dataset: {ds['kind']}, {ds['episodes']} episodes of {ds['objects']} objects "
        f"({ds['ood_objects']} in OOD pairs), {ds['windows']} windows, manifest sha256 "
        f"`{ds['manifest_sha256'][:16]}`, text {ds['text']['describer']} + "
        f"{ds['text']['encoder']}"
    )
    if results.get("combined_from"):  # rows trained as separate runs (experiments.combine_runs)
        return lines + [
            "",
            (f"- Combined by `{_portable(results['command'])}`; preset `{results['preset']}`; "
            f"seeds {config['seeds']}; epochs {', '.join(map(str, epochs))}; each row's run:"),
            *("  " + _portable_json(line) for line in tables.source_lines(results)),
            dataset,
            "",
        ]
    if results.get("merged_from"):  # seeds trained as separate runs (experiments.merge_seeds)
        return lines + [
            "",
            (f"- Merged by `{_portable(results['command'])}`; preset `{results['preset']}`; "
            f"seeds {config['seeds']}; epochs {', '.join(map(str, epochs))}; each seed's run:"),
            *(
                f"  - seeds {m['seeds']}: `{_portable(m['command'])}` ({m['device']}, "
                f"{m['wall_time_s']:.0f} s, finished {m['finished']})"
                for m in results["merged_from"]
            ),
            dataset,
            "",
        ]
    phases = ", ".join(f"{k} {v:.0f} s" for k, v in results["phases_s"].items())
    log = run_dir / "phases.json"
    invocations = read_json(log) if log.exists() else [{"total_s": results["wall_time_s"]}]
    total = sum(i["total_s"] for i in invocations)
    dirty = " (with local changes)" if src.get("dirty") else ""
    lines += [
        "",
        f"- Command: `{_portable(results['command'])}`",
        (
            f"- Device: {dev['label']}; preset `{results['preset']}`; seeds "
            f"{config['seeds']}; epochs {', '.join(map(str, epochs))}"
        ),
        (
            f"- Wall time: {total:.0f} s over {len(invocations)} invocation(s); the last one "
            f"{results['wall_time_s']:.0f} s (phases: {phases})"
        ),
        dataset,
        f"- Finished {results['finished']}; source {src.get('commit') or 'unknown'}{dirty}",
    ]
    reused = [
        f"{row['key']} from `{row['reused_from']}`"
        for row in results["rows"]
        if row.get("reused_from")
    ]
    if reused:  # their training time is that of the run they come from, not in this wall time
        lines.append(f"- Rows reused from earlier runs (`--reuse`): {', '.join(reused)}")
    lines.append("")
    return lines


def _finished(run_dir: Path) -> bool:
    path = run_dir / "results.json"
    return path.exists() and bool(read_json(path).get("complete"))


def build(run_dirs: list[Path], argv_text: str, notes: str | None = None) -> str:
    lines = [
        "# Results",
        "",
        (
            f"Generated by `python -m experiments.results_md {argv_text}` on {utc_now()} from "
            "the runs' results.json and config.json; no number here is typed by hand. "
            "Regenerate it after new runs instead of editing it."
        ),
        "",
        tables.LEGEND,
        "",
    ]
    all_rows, unfinished = [], []
    for d in run_dirs:
        path = d / "results.json"
        if not path.exists():
            unfinished.append(f"- {d}: no results.json (not run, or stopped before any row)")
            continue
        results, config = read_json(path), read_json(d / "config.json")
        if not results.get("complete"):
            unfinished.append(
                f"- {d}: incomplete ({results.get('note')}); "
                f"{len(results['rows'])} row(s) finished, resume with --resume"
            )
            continue
        lines += _run_section(d, results, config)
        all_rows += _run_rows(d, results, config)
    if unfinished:
        lines += ["## Unfinished runs", "", *unfinished, ""]
    lines += _finding_lines(evaluate_findings(_unique_rows(all_rows)))
    if notes:
        # Prose kept in git (what is missing, what differs from the paper's set-up); the
        # numbers above are the only numbers in the file.
        lines += ["", notes.strip()]
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m experiments.results_md", description=__doc__.split("\n")[0]
    )
    parser.add_argument("runs", nargs="+", type=Path, help="run folders (with results.json)")
    parser.add_argument("--out", type=Path, default=Path("RESULTS.md"))
    parser.add_argument(
        "--notes", type=Path, default=None, help="markdown appended as is (prose, no numbers)"
    )
    parser.add_argument(
        "--archive",
        type=Path,
        default=None,
        help="copy each finished run's record here (DIR/<run>/) and build from the copies",
    )
    args = parser.parse_args(argv)
    runs = args.runs
    if args.archive:
        runs = [archive_run(d, args.archive) if _finished(d) else d for d in args.runs]
    text = build(
        runs,
        " ".join(str(r) for r in runs)
        + (f" --out {args.out}" if args.out != Path("RESULTS.md") else "")
        + (f" --notes {args.notes}" if args.notes else ""),
        notes=args.notes.read_text() if args.notes else None,
    )
    write_text(args.out, text)
    print(f"wrote {args.out} from {len(args.runs)} run folder(s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
