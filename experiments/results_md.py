"""Generate RESULTS.md from run folders: every number comes from a run's results.json.

    python -m experiments.results_md runs/heldout runs/table2 ... [--out RESULTS.md] [--archive DIR]

The file reads top down: a summary of every paper table, each row from the largest-scale run that
has it, then the one of more seeds, then the latest (ours beside the paper's); the paper's findings,
checked; the notes (`--notes`); then per finished run its table (paper layout), the command, the
device (card, or CPU model and cores), the preset, seeds and epochs, the wall time and the dataset;
last, an archive of the superseded runs (a later run of the same script, preset and rows finished
after them, and no summary row comes from them). The paper's findings are each checked against every
comparable pair of our rows of every run given, archived or not (experiments.findings): the verdict
is computed, never typed; for pairs of rows of the object-level cross-validation with the paired
per-object difference and its interval (experiments.paired, from the rows' metrics_seed*.json).
Unfinished runs are listed as such with no numbers.

Run folders hold checkpoints and stay outside git, so `--archive DIR` first copies each finished
run's record (results.json, config.json, phases.json, and each row's metrics_seed*.json with its
per-epoch history and its row_result.json; machine paths shortened) into DIR/<run>/ and writes
the file from those copies: with DIR in git, RESULTS.md can be regenerated on any checkout
(`python -m experiments.results_md results/* --notes docs/results_notes.md`), and an archived
record's rows can be taken by `--reuse` or `experiments.combine_runs --reuse` like a run's. A run
folder that is not on this machine but whose record is in DIR is read from DIR.

`--notes FILE` appends markdown prose after the findings. Its numbers are placeholders filled from
the run records, never typed:

- `{{RUN:ROW:METRIC}}`: the mean of METRIC (a table column, e.g. `mass_acc`, `stiffness_mape`)
  in the row keyed ROW of the results.json of the run folder named RUN (one given on the command
  line), formatted as the tables print it (accuracies 3 decimals, MAPE 2);
- `{{RUN:ROW:METRIC:std}}`: that row's seed std; `{{RUN:ROW:METRIC:seed=S}}`: seed S's value;
  `{{RUN:ROW:METRIC:paper}}`: the paper's value for that row (as the tables print it);
- `{{file:PATH:KEY.KEY...}}`, optionally `{{file:PATH:KEY.KEY...:FMT}}`: the value at that key
  path (list items by index) of the JSON file PATH under results/ (relative to the repository),
  e.g. a row's per-epoch history in a metrics_seed*.json or a wall time; FMT is a Python format
  spec (`.0f`), else integers as they are and other numbers with 3 decimals.

A placeholder naming a run, row, metric, seed, file or key that is not there stops the build
with an error that names it.

`--readme README.md` rewrites the headline block of the README (between HEADLINE_BEGIN and
HEADLINE_END) with the held-out-object row of Table II at its largest scale and the main job's
(`make heldout`: heldout.py, `cpu` preset, the embedded dataset) beside the paper's.
"""

from __future__ import annotations

import argparse
import math
import re
import shlex
import sys
from pathlib import Path

from data_pipeline.splits import OBJECT_CV
from experiments import grasping_report, paired, paper_reference, tables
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
            (
                f"- Combined by `{_portable(results['command'])}`; preset `{results['preset']}`; "
                f"seeds {config['seeds']}; epochs {', '.join(map(str, epochs))}; each row's run:"
            ),
            *("  " + _portable_json(line) for line in tables.source_lines(results)),
            dataset,
            "",
        ]
    if results.get("merged_from"):  # seeds trained as separate runs (experiments.merge_seeds)
        return lines + [
            "",
            (
                f"- Merged by `{_portable(results['command'])}`; preset `{results['preset']}`; "
                f"seeds {config['seeds']}; epochs {', '.join(map(str, epochs))}; each seed's run:"
            ),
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


# Which run stands for a paper row: the paper's preset over the CPU preset, then the larger
# dataset, then the later run.
_PRESET_SCALE = {"paper": 2, "cpu": 1}
PAPER_TABLES = (
    ("Table II", paper_reference.TABLE_II),
    ("Table III", paper_reference.TABLE_III),
    ("Table IV", paper_reference.TABLE_IV),
    ("Table V", paper_reference.TABLE_V),
)
HEADLINE_BEGIN = "<!-- headline: generated by `python -m experiments.results_md ... --readme` -->"
HEADLINE_END = "<!-- end of headline -->"
# A few columns, so that the README's table fits a screen; RESULTS.md has them all.
HEADLINE_COLUMNS = (
    "mass_acc", "stiffness_mae", "stiffness_mape", "stiffness_pearson_r", "friction_acc",
)  # fmt: skip


def _scale(results: dict, row: dict) -> tuple:
    # seeds before recency: a later run of fewer seeds (a variant tried on one GPU session's
    # time) does not replace a row measured on more
    return (
        _PRESET_SCALE.get(results["preset"], 0),
        results["dataset"]["episodes"],
        row["n_seeds"],
        results["finished"],
    )


def _kind(results: dict) -> tuple:
    """What a run measures; a later run of the same kind supersedes it."""
    return (results["script"], results["preset"], tuple(r["label"] for r in results["rows"]))


def _paper_rows(results: dict, table: str, label: str) -> list[dict]:
    """The run's rows of the paper's own protocol for that paper row (not a CV stand-in)."""
    return [
        r
        for r in results["rows"]
        if (r.get("paper") or {}).get("table") == table and r["paper"]["label"] == label
    ]


def summary_choice(runs: list[tuple[Path, dict]]) -> dict:
    """Per paper table, per paper row (paper order): (run dir, results, row) of the run of the
    largest scale that has the row, or None."""
    chosen = {}
    for table, reference in PAPER_TABLES:
        for ref in reference.values():
            found = [
                (_scale(res, r), d, res, r) for d, res in runs for r in _paper_rows(res, *ref[:2])
            ]
            best = max(found, key=lambda f: f[0]) if found else None
            chosen[(table, ref.label)] = (ref, best[1:] if best else None)
    return chosen


# The options of experiments/heldout.py that change what is trained or tested; the main job
# (`make heldout`) leaves them all at the script's defaults.
_RECIPE_OPTIONS = (
    "seeds", "first_seed", "epochs", "windows_per_episode", "batch_size",
    "val_windows_per_episode", "learning_rate", "ablation", "loss", "weighting", "ood",
    "overrides", "describer", "encoder", "cv_folds",
)  # fmt: skip


def _is_main_job(run_dir: Path, results: dict) -> bool:
    if not (
        results["script"] == "heldout"
        and results["preset"] == "cpu"
        and results["dataset"]["kind"] == "sim-default"
    ):
        return False
    from experiments import cli, heldout

    defaults = vars(cli.build_parser(heldout.SPEC).parse_args([]))
    options = read_json(run_dir / "config.json").get("options", {})
    return all(options.get(k, defaults[k]) == defaults[k] for k in _RECIPE_OPTIONS)


def main_job(runs: list[tuple[Path, dict]]):
    """(run dir, results, row) of the latest main job (`make heldout`: the held-out script on the
    default dataset with the `cpu` preset and no option that changes the recipe), or None."""
    found = [
        (res["finished"], d, res, r)
        for d, res in runs
        if _is_main_job(d, res)
        for r in _paper_rows(res, "Table II", paper_reference.TABLE_II["held_out_object"].label)
    ]
    return max(found, key=lambda f: f[0])[1:] if found else None


def _ours_line(label: str, run_dir: Path, row: dict) -> tables.TableLine:
    seeds = row["n_seeds"]
    return tables.TableLine(
        f"{label} — ours ({run_dir.name}, {seeds} seed{'s' * (seeds != 1)})",
        "ours",
        row["mean"],
        row["std"],
    )


def _paper_line(ref) -> tables.TableLine:
    return tables.TableLine(f"{ref.label} — paper ({ref.table})", "paper", ref.mean, ref.std)


def _run_line(run_dir: Path, results: dict) -> str:
    ds = results["dataset"]
    return (
        f"- `{run_dir.name}`: preset `{results['preset']}` on {results['device']['label']}; "
        f"{ds['episodes']} episodes of {ds['objects']} objects (manifest "
        f"`{ds['manifest_sha256'][:16]}`); finished {results['finished'][:10]}"
    )


def headline_markdown(runs: list[tuple[Path, dict]], columns=HEADLINE_COLUMNS) -> str:
    """Table II's held-out-object row at its largest scale and the main job's, beside the paper's;
    the runs they come from below."""
    ref = paper_reference.TABLE_II["held_out_object"]
    _, best = summary_choice(runs)[("Table II", ref.label)]
    picked = [p for p in (best, main_job(runs)) if p is not None]
    picked = list({id(p[2]): p for p in picked}.values())  # the same run once
    lines = [_ours_line(ref.label, d, row) for d, _, row in picked] + [_paper_line(ref)]
    return "\n".join(
        [
            tables.markdown_table(lines, "Held-out objects (Table II)", columns),
            "",
            *(_run_line(d, res) for d, res, _ in picked),
        ]
    )


def _summary_lines(runs: list[tuple[Path, dict]]) -> list[str]:
    lines = [
        "## Summary: every table at its largest scale",
        "",
        (
            "Each of our rows comes from the run of the largest scale that has it (the `paper` "
            "preset over `cpu`, then the larger dataset, then more seeds, then the later run); the "
            "paper's rows below ours. The first table is the held-out-object row at that scale and "
            "in the main job (`make heldout`). Each run's own section below has its command and "
            "timings."
        ),
        "",
        headline_markdown(runs, columns=None),
        "",
    ]
    chosen = summary_choice(runs)
    for table, reference in PAPER_TABLES:
        picked = [(ref, best) for (t, _), (ref, best) in chosen.items() if t == table]
        ours = [_ours_line(ref.label, best[0], best[2]) for ref, best in picked if best]
        first = "Setting" if table == "Table II" else "Experiment"
        lines += [
            f"### {table}",
            "",
            tables.markdown_table(ours + [_paper_line(ref) for ref, _ in picked], first),
            "",
        ]
        missing = [ref.label for ref, best in picked if best is None]
        if missing:
            lines += [f"- Not run: {', '.join(missing)}"]
        used = {best[0]: best[1] for _, best in picked if best}
        lines += [_run_line(d, res) for d, res in used.items()] + [""]
    return lines


def superseded(runs: list[tuple[Path, dict]]) -> set[Path]:
    """Runs that a later run of the same kind replaces and that no summary row comes from."""
    kept = {best[0] for _, best in summary_choice(runs).values() if best}
    job = main_job(runs)
    if job:
        kept.add(job[0])
    return {
        d
        for d, res in runs
        if d not in kept
        and any(
            _kind(other) == _kind(res) and other["finished"] > res["finished"] for _, other in runs
        )
    }


def rewrite_headline(readme: Path, block: str) -> None:
    """Replace the text between the README's headline markers with `block`."""
    text = readme.read_text()
    try:
        head, rest = text.split(HEADLINE_BEGIN, 1)
        _, tail = rest.split(HEADLINE_END, 1)
    except ValueError:
        raise SystemExit(
            f"{readme}: no headline block ({HEADLINE_BEGIN} ... {HEADLINE_END})"
        ) from None
    write_text(readme, f"{head}{HEADLINE_BEGIN}\n{block}\n{HEADLINE_END}{tail}")


def _finished(run_dir: Path) -> bool:
    path = run_dir / "results.json"
    return path.exists() and bool(read_json(path).get("complete"))


def read_runs(run_dirs: list[Path]) -> tuple[list[tuple[Path, dict, dict]], list[str]]:
    """The finished runs as (dir, results, config), and a line for each unfinished one."""
    finished, unfinished = [], []
    for d in run_dirs:
        path = d / "results.json"
        if not path.exists():
            unfinished.append(f"- {d}: no results.json (not run, or stopped before any row)")
            continue
        results = read_json(path)
        if not results.get("complete"):
            unfinished.append(
                f"- {d}: incomplete ({results.get('note')}); "
                f"{len(results['rows'])} row(s) finished, resume with --resume"
            )
            continue
        finished.append((d, results, read_json(d / "config.json")))
    return finished, unfinished


REPO = Path(__file__).resolve().parents[1]
_PLACEHOLDER = re.compile(r"\{\{([^{}]*)\}\}")


def _file_value(fields: list[str]) -> str:
    if len(fields) not in (3, 4):
        raise ValueError("expected file:PATH:KEY.PATH[:FMT]")
    rel, keys = Path(fields[1]), fields[2].split(".")
    path = REPO / rel
    # only the committed run records, so that RESULTS.md regenerates on any checkout
    if rel.is_absolute() or rel.parts[:1] != ("results",) or ".." in rel.parts:
        raise ValueError(f"{rel}: not a path under results/")
    if not path.is_file():
        raise ValueError(f"{rel}: no such file")
    value = read_json(path)
    for k in keys:
        try:
            value = value[int(k)] if isinstance(value, list) else value[k]
        except (KeyError, IndexError, ValueError, TypeError):
            raise ValueError(f"{rel}: no key {k!r} at {fields[2]!r}") from None
    is_number = isinstance(value, (int, float)) and not isinstance(value, bool)
    if not is_number:
        raise ValueError(f"{rel}: {fields[2]!r} is not a number")
    if len(fields) == 4:
        return format(value, fields[3])
    return str(value) if isinstance(value, int) else f"{value:.3f}"


def _row_value(fields: list[str], runs: dict[str, dict]) -> str:
    if len(fields) not in (3, 4):
        raise ValueError("expected RUN:ROW:METRIC[:std|:paper|:seed=S] or file:PATH:KEY.PATH[:FMT]")
    run, key, metric = fields[:3]
    if run not in runs:
        raise ValueError(f"no run {run!r} among the runs given")
    rows = [r for r in runs[run]["rows"] if r["key"] == key]
    if len(rows) != 1:
        raise ValueError(f"run {run!r} has {len(rows)} rows keyed {key!r}")
    row = rows[0]
    if metric not in tables.COLUMN_KEYS or metric not in row["mean"]:
        raise ValueError(f"no metric {metric!r} in {run}/{key}")
    which = fields[3] if len(fields) == 4 else "mean"
    if which == "mean":
        value = row["mean"][metric]
    elif which == "std":
        value = row["std"].get(metric)
    elif which == "paper":
        value = ((row.get("paper") or {}).get("mean") or {}).get(metric)
    elif which.startswith("seed=") and which[5:].isdigit() and int(which[5:]) in row["seeds"]:
        value = row["per_seed"][row["seeds"].index(int(which[5:]))].get(metric)
    else:
        raise ValueError(f"{which!r} is not std, paper or seed=S of the seeds {row['seeds']}")
    # a single seed's std is NaN: no number to print
    if value is None or math.isnan(value):
        raise ValueError(f"{run}/{key} has no {which} of {metric}")
    return _fmt(value, metric)


def render_notes(notes: str, runs: list[tuple[Path, dict]]) -> str:
    """The notes with every placeholder (module docstring) replaced by its value from the records;
    ValueError naming the placeholder for one that names nothing there, or a stray brace pair."""
    by_name = {d.name: res for d, res in runs}

    def value(m: re.Match) -> str:
        fields = m.group(1).split(":")
        try:
            if fields[0] == "file":
                return _file_value(fields)
            return _row_value(fields, by_name)
        except ValueError as e:
            raise ValueError(f"notes placeholder {m.group(0)}: {e}") from None

    text = _PLACEHOLDER.sub(value, notes)
    for stray in ("{{", "}}"):
        if stray in text:
            raise ValueError(f"notes: unmatched {stray!r} near {text[text.index(stray) :][:60]!r}")
    return text


def grasping_command(run_dir: Path, config: dict, results: dict) -> str:
    """The grasping command that reproduces a run, from its records: the dataset folder's name,
    the preset, the methods, the training steps (each method's train.json), the trials per
    object and the conditions that ran."""
    methods = config["methods"]
    steps = {
        read_json(run_dir / m / "train.json")["train_config"]["steps"]
        for m in methods
        if (run_dir / m / "train.json").is_file()
    }
    parts = [
        "python experiments/grasping.py",
        f"--data {config['data']['dir_name']}",
        f"--preset {config['preset']}",
        f"--methods {','.join(methods)}",
    ]
    if len(steps) == 1:
        parts.append(f"--steps {steps.pop()}")
    parts.append(f"--trials-per-object {config['trials_per_object']}")
    if "phys/reversed" in results["eval_s"]:
        parts.append("--reversed-control")
    if "phys/pred" in results["eval_s"]:
        parts.append(f"--predictor {config.get('predictor', {}).get('run', 'RUN_DIR')}")
    return " ".join(parts)


def grasping_section(run_dir: Path) -> list[str]:
    """The grasping experiment's generated tables (experiments/grasping_report.py) and where
    they ran: the policy results of Sec. V-B (outcomes figure, Table VI). Rendered from the
    record's numbers with the current findings' rules (`grasping_report.revise_findings`), not
    copied from its stored table."""
    results, config = read_json(run_dir / "results.json"), read_json(run_dir / "config.json")
    dev = config.get("device", {})
    where = dev.get("label", "unknown device")
    seconds = sum(t["train_s"] for t in results["training"].values()) + sum(
        results["eval_s"].values()
    )
    return [
        f"## Grasping policies ({run_dir.name})",
        "",
        (
            f"`{grasping_command(run_dir, config, results)}` ({where}, created "
            f"{config['created']}; training and closed-loop evaluation {seconds / 60:.0f} min; "
            f"figures `outcomes.png` and `force_trend.png` in its record `{run_dir.name}`)."
        ),
        "",
        grasping_report.markdown(grasping_report.revise_findings(results)).rstrip("\n"),
        "",
    ]


def policy_sweep_command(record: dict) -> str:
    """The policy_sweep command that reproduces a sweep, from its sweep.json."""
    parts = [
        "python experiments/policy_sweep.py",
        f"--data {record['data']['dir_name']}",
        f"--field {record['field']}",
        "--values " + ",".join(str(r["value"]) for r in record["rows"]),
        f"--preset {record['preset']}",
        "--seeds " + ",".join(map(str, record["seeds"])),
        "--modes " + ",".join(record["modes"]),
    ]
    if record.get("steps") is not None:
        parts.append(f"--steps {record['steps']}")
    if record.get("closed_loop_trials_per_object"):
        parts.append(f"--closed-loop-trials {record['closed_loop_trials_per_object']}")
    return " ".join(parts)


def policy_sweep_section(sweep_dir: Path) -> list[str]:
    """A policy setting chosen on validation (experiments/policy_sweep.py): its table rendered
    from the sweep's sweep.json, with the command and where it ran."""
    from experiments.policy_sweep import table_markdown

    record = read_json(sweep_dir / "sweep.json")
    where = record.get("device", {}).get("label", "unknown device")
    return [
        f"## Policy setting `{record['field']}` ({sweep_dir.name})",
        "",
        (
            f"`{policy_sweep_command(record)}` ({where}, finished {record['finished']}; "
            f"{record['n_train']} training and {record['n_val']} validation demonstrations; "
            f"figure `sweep.png` in its record `{sweep_dir.name}`)."
        ),
        "",
        table_markdown(record["field"], record, record["modes"]).rstrip("\n"),
        "",
    ]


def build(
    run_dirs: list[Path],
    argv_text: str,
    notes: str | None = None,
    grasping: list[Path] | None = None,
    policy_sweeps: list[Path] | None = None,
) -> str:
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
    finished, unfinished = read_runs(run_dirs)
    runs = [(d, res) for d, res, _ in finished]
    old = superseded(runs)
    all_rows = []
    for d, results, config in finished:
        all_rows += _run_rows(d, results, config)
    if finished:
        lines += _summary_lines(runs)
    lines += _finding_lines(evaluate_findings(_unique_rows(all_rows)))
    if notes:
        # Prose kept in git (what is missing, what differs from the paper's set-up), after the
        # findings it explains.
        lines += ["", render_notes(notes, runs).strip()]
    if grasping:
        lines += ["", "# The grasping policy (Sec. V-B)", ""]
        for d in grasping:
            lines += grasping_section(d)
    if policy_sweeps:
        lines += ["", "# Policy settings chosen on validation demonstrations", ""]
        for d in policy_sweeps:
            lines += policy_sweep_section(d)
    lines += ["", "# Runs", "", "Every current run, in the order given on the command line.", ""]
    for d, results, config in finished:
        if d not in old:
            lines += _run_section(d, results, config)
    if unfinished:
        lines += ["## Unfinished runs", "", *unfinished, ""]
    if old:
        lines += [
            "# Archive: superseded runs",
            "",
            (
                "Runs that a later run of the same script, preset and rows replaces; kept for the "
                "findings above, which compare every run."
            ),
            "",
        ]
        for d, results, config in finished:
            if d in old:
                lines += _run_section(d, results, config)
    return "\n".join(lines).rstrip("\n") + "\n"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m experiments.results_md", description=__doc__.split("\n")[0]
    )
    parser.add_argument("runs", nargs="+", type=Path, help="run folders (with results.json)")
    parser.add_argument("--out", type=Path, default=Path("RESULTS.md"))
    parser.add_argument(
        "--notes",
        type=Path,
        default=None,
        help="markdown appended after the findings; its numbers are placeholders filled from "
        "the runs' records: {{RUN:ROW:METRIC}} (the row's mean), {{RUN:ROW:METRIC:std}}, "
        "{{RUN:ROW:METRIC:seed=S}}, {{RUN:ROW:METRIC:paper}}, "
        "{{file:results/PATH.json:KEY.PATH[:FMT]}} (module docstring)",
    )
    parser.add_argument(
        "--archive",
        type=Path,
        default=None,
        help="copy each finished run's record here (DIR/<run>/) and build from the copies; a run "
        "folder missing here is read from its record in DIR",
    )
    parser.add_argument(
        "--readme",
        type=Path,
        default=None,
        help="also rewrite this file's headline block (the held-out-object results)",
    )
    parser.add_argument(
        "--grasping",
        type=Path,
        nargs="+",
        default=None,
        help="finished experiments/grasping.py run folders (their tables get a section)",
    )
    parser.add_argument(
        "--policy-sweeps",
        type=Path,
        nargs="+",
        default=None,
        help="finished experiments/policy_sweep.py folders (with sweep.json; a section each)",
    )
    args = parser.parse_args(argv)
    runs = args.runs
    if args.archive:
        runs = [_archived(d, args.archive) for d in args.runs]
    text = build(
        runs,
        " ".join(str(r) for r in runs)
        + (f" --out {args.out}" if args.out != Path("RESULTS.md") else "")
        + (f" --notes {args.notes}" if args.notes else "")
        + (f" --readme {args.readme}" if args.readme else "")
        + (" --grasping " + " ".join(map(str, args.grasping)) if args.grasping else "")
        + (
            " --policy-sweeps " + " ".join(map(str, args.policy_sweeps))
            if args.policy_sweeps
            else ""
        ),
        notes=args.notes.read_text() if args.notes else None,
        grasping=args.grasping,
        policy_sweeps=args.policy_sweeps,
    )
    write_text(args.out, text)
    if args.readme:
        finished, _ = read_runs(runs)
        rewrite_headline(args.readme, headline_markdown([(d, res) for d, res, _ in finished]))
    print(f"wrote {args.out} from {len(args.runs)} run folder(s)")
    return 0


def _archived(run_dir: Path, archive_dir: Path) -> Path:
    """The run's archived record: refreshed from the run when it is here, else the copy kept."""
    if _finished(run_dir):
        return archive_run(run_dir, archive_dir)
    kept = archive_dir / run_dir.name
    if not run_dir.exists() and _finished(kept):
        print(f"{run_dir}: not here, using its record {kept}", file=sys.stderr)
        return kept
    return run_dir


if __name__ == "__main__":
    sys.exit(main())
